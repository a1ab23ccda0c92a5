"""The bundled default models: present, as their metadata says, and usable with no flags."""

import json
from pathlib import Path

import jsonschema
import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.detect.registry import open_segmenter
from spdpose.detect.rgbd import RgbdSegmenter
from spdpose.models import bundled_models, default_deformnet, default_segmenter
from spdpose.models.info import inspect_model
from spdpose.pipeline.deformnet import DeformNetSession

from ..cli_runner import run_cli

ROOT = Path(__file__).resolve().parents[2]
FRAME = ROOT / "examples" / "frame"


def test_bundled_deformnet_matches_its_card():
    path = default_deformnet()
    assert path is not None and path.name == "deformnet_lite.onnx"
    session = DeformNetSession(path)
    assert session.categories == list(CATEGORIES)
    assert (session.crop_size, session.n_pts, session.nv_prior) == (96, 1024, 1024)
    # the priors inside are the committed learned priors
    assert np.array_equal(session.priors, np.load(ROOT / "models/priors/priors_synth.npy"))
    meta = session._session.get_modelmeta().custom_metadata_map
    training = json.loads(meta["spdpose.training"])
    assert training["steps"] > 0 and training["samples_seen"] == training["steps"] * 16
    info = inspect_model(path)
    assert info.gflop is not None and info.gflop <= 2.0  # the budget per instance


def test_bundled_segmenter_is_the_rgbd_one():
    path = default_segmenter()
    assert path is not None and path.name == "segmenter_lite.onnx"
    seg = open_segmenter(path)
    assert isinstance(seg, RgbdSegmenter) and seg.categories == list(CATEGORIES)
    assert seg.spec.input_scale == 0.5 and seg.spec.stride == 16
    # its second stage, the bundled instance classifier beside it
    assert seg.classifier is not None and seg.classifier.path.name == "classifier_lite.onnx"
    assert seg.classifier.categories == list(CATEGORIES)
    assert {p.name for p in bundled_models()} == {"deformnet_lite.onnx", "segmenter_lite.onnx",
                                                  "classifier_lite.onnx",
                                                  "classifier_geometric.onnx"}


def test_predict_with_no_model_flags_uses_both(tmp_path):
    out = tmp_path / "out"
    res = run_cli("predict", FRAME / "0007_color.png", FRAME / "0007_depth.png", "-o", out,
                  "--no-timings", "--detector", "segmenter")
    assert res.exit_code == 0, res.stderr
    assert "bundled segmenter" in res.stderr
    doc = json.loads((out / "0007.json").read_text())
    schema = json.loads((ROOT / "spdpose/schema/frame.schema.json").read_text())
    jsonschema.validate(doc, schema)
    assert doc["model"]["name"] == "deformnet_lite"
    assert doc["inputs"]["segmenter"]["kind"] == "segmenter-rgbd"
    assert doc["inputs"]["segmenter"]["classifier"]["name"] == "classifier_lite"
    # the bundled segmenter's own threshold (chosen on seed-98 frames, models/README.md), read
    # here straight from the file's metadata
    import onnxruntime as ort

    meta = ort.InferenceSession(str(default_segmenter()), providers=["CPUExecutionProvider"]
                                ).get_modelmeta().custom_metadata_map
    assert doc["inputs"]["segmenter"]["score_threshold"] == float(meta["spdpose.score_threshold"])
    # the frame's ground truth holds a bottle, a can and three mugs: every detection lies on a
    # labelled object of its category (centre within 5 cm), at least four distinct ones
    label = json.loads((FRAME / "0007_label.json").read_text())
    truth = [(i["category"], np.asarray(i["translation"])) for i in label["instances"]]

    def match(obj):
        return next((k for k, (c, t) in enumerate(truth) if c == obj["category"]
                     and np.linalg.norm(t - obj["translation"]) < 0.05), None)

    matched = [match(o) for o in doc["objects"]]
    assert len({k for k in matched if k is not None}) >= 4
    assert None not in matched, [o["category"] for o in doc["objects"]]
    for obj in doc["objects"]:
        r = np.asarray(obj["rotation"])
        assert np.allclose(r @ r.T, np.eye(3), atol=1e-6) and np.linalg.det(r) > 0
        assert obj["category"] in CATEGORIES and all(s > 0 for s in obj["size"])


def test_python_api_with_the_bundled_models_gives_what_predict_gives(tmp_path):
    # The README's Python example for the bundled models: the segmenter's detect() without a
    # threshold uses the file's own (as `spdpose predict` does), and the results equal the CLI's.
    from spdpose import Predictor, load_frame, load_intrinsics

    segmenter = open_segmenter(default_segmenter())
    frame = load_frame(FRAME / "0007_color.png", FRAME / "0007_depth.png",
                       load_intrinsics(FRAME / "intrinsics.json"))
    dets = segmenter.detect(frame.rgb, frame.depth.metres, intrinsics=frame.intrinsics)
    explicit = segmenter.detect(frame.rgb, frame.depth.metres, intrinsics=frame.intrinsics,
                                score_threshold=segmenter.default_score_threshold)
    loose = segmenter.detect(frame.rgb, frame.depth.metres, intrinsics=frame.intrinsics,
                             score_threshold=0.0)
    assert [(d.category, d.score) for d in dets] == [(d.category, d.score) for d in explicit]
    assert all(d.score >= segmenter.default_score_threshold for d in dets)
    assert len(loose) >= len(dets)
    result = Predictor(default_deformnet()).predict(frame, dets, seed=0)
    res = run_cli("predict", FRAME / "0007_color.png", FRAME / "0007_depth.png", "-o", "-",
                  "--no-timings", "--detector", "segmenter")
    assert res.exit_code == 0, res.stderr
    cli = json.loads(res.stdout)["objects"]
    assert [o.category for o in result.objects] == [o["category"] for o in cli]
    for obj, other in zip(result.objects, cli, strict=True):
        np.testing.assert_allclose(obj.translation, other["translation"], atol=1e-9)
        np.testing.assert_allclose(obj.size, other["size"], atol=1e-9)


def test_models_command_lists_the_bundled_files():
    res = run_cli("models", "--json")
    assert res.exit_code == 0
    kinds = {d["path"].rsplit("/", 1)[-1]: d["kind"] for d in json.loads(res.stdout)}
    assert kinds == {"deformnet_lite.onnx": "deformnet", "segmenter_lite.onnx": "segmenter-rgbd",
                     "classifier_lite.onnx": "instance-classifier",
                     "classifier_geometric.onnx": "instance-classifier"}


def test_batch_detects_frames_without_masks_with_the_bundled_segmenter(tmp_path):
    import shutil

    folder = tmp_path / "frames"
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    shutil.copy(FRAME / "0007_color.png", folder / "rgb" / "0000.png")
    shutil.copy(FRAME / "0007_depth.png", folder / "depth" / "0000.png")
    shutil.copy(FRAME / "intrinsics.json", folder / "intrinsics.json")
    res = run_cli("batch", folder, "-o", tmp_path / "out", "--no-ply", "--quiet",
                  "--detector", "segmenter")
    assert res.exit_code == 0, res.stderr
    docs = [json.loads(x) for x in (tmp_path / "out" / "results.jsonl").read_text().splitlines()]
    assert len(docs) == 1 and docs[0]["inputs"]["segmenter"]["kind"] == "segmenter-rgbd"


def _torch_or_skip():
    import pytest

    return pytest.importorskip("torch", reason="the train extra (PyTorch) is not installed")


def test_bundled_deformnet_loads_into_pytorch_for_training():
    """The bundled ONNX file's weights, read back into the PyTorch network (what `spdpose train
    --init-from` starts from), compute what the file computes, on inputs other than the probe's
    (an independent forward pass)."""
    torch = _torch_or_skip()
    from spdpose.train.export import deformnet_trace, random_inputs
    from spdpose.train.init_from import file_metadata, load_onnx_weights
    from spdpose.train.network import DeformNet, DeformNetConfig

    session = DeformNetSession(default_deformnet())
    assert session.nocs_in_graph  # the softmax and product below are onnxruntime's
    meta = file_metadata(default_deformnet())
    net = DeformNet(DeformNetConfig.from_dict(json.loads(meta["spdpose.network_config"])),
                    select_rows=True)
    load_onnx_weights(net, default_deformnet(), deformnet_trace(6, 1024, crop_size=96, n_pts=1024))
    net.eval()
    points, img, choose, cat_id, _ = random_inputs(3, 1024, 96, 1024, len(CATEGORIES), seed=5)
    prior = session.priors[cat_id]
    with torch.no_grad():
        assign, deltas = net(*(torch.from_numpy(a) for a in (points, img, choose, cat_id, prior)))
    out = session.run(points, img, choose, cat_id)
    shape = prior + deltas.numpy()
    nocs = torch.softmax(assign, dim=2).numpy() @ shape
    assert np.abs(out.shape - shape).max() < 1e-4
    assert np.abs(out.nocs - nocs).max() < 1e-4


def test_bundled_segmenter_loads_into_pytorch_for_training():
    torch = _torch_or_skip()
    from spdpose.train.init_from import load_onnx_weights
    from spdpose.train.segmenter import RgbdSegNet, segmenter_trace

    seg = open_segmenter(default_segmenter())
    net = RgbdSegNet(len(CATEGORIES))
    load_onnx_weights(net, default_segmenter(), segmenter_trace())
    net.eval()
    x = np.random.default_rng(0).normal(0, 1, (1, 5, 96, 128)).astype(np.float32)
    with torch.no_grad():
        cls, bnd = net(torch.from_numpy(x))
    got = seg._session.run(None, {seg._session.get_inputs()[0].name: x})
    assert np.abs(got[0] - cls.numpy()).max() < 1e-4
    assert np.abs(got[1] - bnd.numpy()).max() < 1e-4


def test_bundled_classifier_loads_into_pytorch_for_training():
    """The bundled classifier's weights in PyTorch compute what the file computes on the example
    frame's labelled instances, and give each its labelled category.
    """
    torch = _torch_or_skip()
    from spdpose.detect.classifier import instance_inputs
    from spdpose.io.images import read_depth, read_rgb
    from spdpose.io.intrinsics import load_intrinsics
    from spdpose.io.nocs_files import read_instance_mask
    from spdpose.pipeline.preprocess import mask_bbox
    from spdpose.train.classifier import InstanceClassifierNet, classifier_trace
    from spdpose.train.init_from import load_onnx_weights

    clf = open_segmenter(default_segmenter()).classifier
    net = InstanceClassifierNet(len(CATEGORIES))
    load_onnx_weights(net, clf.path, classifier_trace(clf.spec))
    net.eval()
    # The example frame's instance masks, as generator 1.1 wrote them with the frame (README
    # there); kept apart from the frame so that predict still detects by itself.
    rgb = read_rgb(FRAME / "0007_color.png")
    depth = read_depth(FRAME / "0007_depth.png").metres
    ids = read_instance_mask(ROOT / "tests" / "data" / "example_0007_mask.png")
    intr = load_intrinsics(FRAME / "intrinsics.json")
    label = json.loads((FRAME / "0007_label.json").read_text())
    images, shapes, truth = [], [], []
    for inst in label["instances"]:
        mask = ids == inst["instance_id"]
        encoded = instance_inputs(rgb, depth, mask, mask_bbox(mask), intr, clf.spec)
        if encoded is not None:
            images.append(encoded[0])
            shapes.append(encoded[1])
            truth.append(inst["category"])
    images, shapes = np.stack(images), np.stack(shapes)
    with torch.no_grad():
        ref = torch.softmax(net(torch.from_numpy(images), torch.from_numpy(shapes)), 1).numpy()
    prob = clf.probabilities(images, shapes)
    assert np.abs(prob - ref).max() < 1e-4
    assert [CATEGORIES[i] for i in prob.argmax(axis=1)] == truth
