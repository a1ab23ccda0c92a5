"""A torchvision Mask R-CNN with random weights exports and runs through predict --segmenter.

Needs torchvision (with the torch it was built for); skipped where it is absent. See
models/README.md for the environment that has it.
"""

import json

import jsonschema
import numpy as np
import pytest

torch = pytest.importorskip("torch")
torchvision = pytest.importorskip("torchvision")

from spdpose.detect.onnx_segmenter import OnnxSegmenter  # noqa: E402
from spdpose.io.images import read_rgb  # noqa: E402
from spdpose.io.results import frame_schema  # noqa: E402

from ..cli_runner import run_cli  # noqa: E402


@pytest.fixture(scope="module")
def exported_maskrcnn(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mrcnn")
    torch.manual_seed(0)
    model = torchvision.models.detection.maskrcnn_resnet50_fpn(
        weights=None, weights_backbone=None, num_classes=7, min_size=480, max_size=640).eval()
    ckpt = folder / "mrcnn.pth"
    torch.save(model.state_dict(), ckpt)
    out = folder / "seg.onnx"
    res = run_cli("export", "maskrcnn", ckpt, "-o", out, "--num-classes", "7", "--min-size", "480",
                  "--max-size", "640")
    assert res.exit_code == 0, res.stderr
    return {"model": model, "onnx": out, "log": res.stderr}


def test_export_matches_torchvision(exported_maskrcnn, box_scene):
    rgb = read_rgb(box_scene["rgb"])
    image = torch.from_numpy(rgb.transpose(2, 0, 1).astype(np.float32) / 255.0)
    with torch.no_grad():
        ref = exported_maskrcnn["model"]([image])[0]
    seg = OnnxSegmenter(exported_maskrcnn["onnx"])
    assert seg.label_map == {1: "bottle", 2: "bowl", 3: "camera", 4: "can", 5: "laptop", 6: "mug"}
    dets = seg.detect(rgb, score_threshold=0.0)
    keep = [k for k in range(len(ref["scores"])) if (ref["masks"][k, 0] >= 0.5).any()]
    assert len(dets) == len(keep)
    ref_scores = sorted((float(ref["scores"][k]) for k in keep), reverse=True)
    np.testing.assert_allclose([d.score for d in dets], ref_scores, atol=1e-4)


def test_predict_with_exported_maskrcnn(exported_maskrcnn, box_scene, tmp_path):
    res = run_cli("predict", box_scene["rgb"], box_scene["depth"], "--segmenter",
                  exported_maskrcnn["onnx"], "--nocs-map", box_scene["coord"],
                  "--score-threshold", "0", "--max-objects", "5", "-o", tmp_path)
    assert res.exit_code == 0, res.stderr
    doc = json.loads((tmp_path / "0000.json").read_text())
    jsonschema.validate(doc, frame_schema())
    assert doc["inputs"]["segmenter"]["kind"] == "segmenter"
    assert len(doc["objects"]) <= 5


def test_coco_flag_needs_a_coco_checkpoint(exported_maskrcnn, tmp_path):
    ckpt = tmp_path / "m.pth"
    torch.save(exported_maskrcnn["model"].state_dict(), ckpt)
    res = run_cli("export", "maskrcnn", ckpt, "-o", tmp_path / "x.onnx", "--coco")
    assert res.exit_code == 2 and "needs a 91-class COCO checkpoint" in res.stderr
