"""The default detector of predict and batch: the geometric one, the named option, and the
fallback to the bundled segmenter when the depth shows no table."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest

from spdpose.detect.choice import DEFAULT_DETECTOR, detector_choice
from spdpose.detect.default import NO_PLANE_WARNING, GeometricWithFallback, open_detector
from spdpose.errors import InputError

from ..cli_runner import run_cli
from .test_geometric import CAMERA, Cylinder, render

ROOT = Path(__file__).resolve().parents[2]


def write(folder, name: str, depth: np.ndarray) -> tuple:
    """A frame's colour and depth PNGs (no masks beside them) and its intrinsics file."""
    folder.mkdir(parents=True, exist_ok=True)
    rgb = np.full(depth.shape + (3,), 90, np.uint8)
    cv2.imwrite(str(folder / f"{name}_color.png"), rgb)
    cv2.imwrite(str(folder / f"{name}_depth.png"), np.round(depth * 1000).astype(np.uint16))
    (folder / "intrinsics.json").write_text(json.dumps(CAMERA.to_dict()))
    return folder / f"{name}_color.png", folder / f"{name}_depth.png"


def test_choice_rule():
    assert detector_choice(None, None, False) == DEFAULT_DETECTOR == "geometric"
    assert detector_choice(None, None, True) is None           # the frame's masks
    assert detector_choice(None, "seg.onnx", False) is None    # --segmenter
    assert detector_choice("segmenter", None, True) == "segmenter"
    with pytest.raises(InputError):
        detector_choice("maskrcnn", None, False)
    with pytest.raises(InputError):
        detector_choice("geometric", "seg.onnx", False)


def test_fallback_when_no_plane():
    depth, _ = render([], table=False, wall_z=0.5)
    det = GeometricWithFallback()
    rgb = np.full(depth.shape + (3,), 90, np.uint8)
    det.detect(rgb, depth, intrinsics=CAMERA)
    assert det.warnings == [NO_PLANE_WARNING]
    assert det.info()["fallback"]["kind"] == "segmenter-rgbd"
    table, _ = render([Cylinder(0.0, 0.0, 0.035, 0.12)])
    det.detect(rgb, table, intrinsics=CAMERA)
    assert det.warnings == [] and "fallback" not in det.info()


def test_open_detector_names():
    assert isinstance(open_detector("geometric"), GeometricWithFallback)
    assert open_detector("segmenter").info()["kind"] == "segmenter-rgbd"
    with pytest.raises(InputError):
        open_detector("nope")


def test_predict_defaults_to_geometric(tmp_path):
    rgb, depth = write(tmp_path / "in", "0000", render([Cylinder(0.0, 0.0, 0.035, 0.12)])[0])
    res = run_cli("predict", rgb, depth, "-o", "-", "-q")
    assert res.exit_code == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["inputs"]["segmenter"]["kind"] == "geometric"
    assert not any("support plane" in w for w in doc["warnings"])
    schema = json.loads((ROOT / "spdpose/schema/frame.schema.json").read_text())
    jsonschema.validate(doc, schema)


def test_predict_warns_and_falls_back_without_a_table(tmp_path):
    rgb, depth = write(tmp_path / "in", "0000", render([], table=False, wall_z=0.5)[0])
    res = run_cli("predict", rgb, depth, "-o", "-", "-q")
    assert res.exit_code == 0, res.stderr
    doc = json.loads(res.stdout)
    assert NO_PLANE_WARNING in doc["warnings"]
    assert doc["inputs"]["segmenter"]["fallback"]["kind"] == "segmenter-rgbd"


def test_predict_named_segmenter(tmp_path):
    rgb, depth = write(tmp_path / "in", "0000", render([Cylinder(0.0, 0.0, 0.035, 0.12)])[0])
    res = run_cli("predict", rgb, depth, "--detector", "segmenter", "-o", "-", "-q")
    assert res.exit_code == 0, res.stderr
    assert json.loads(res.stdout)["inputs"]["segmenter"]["kind"] == "segmenter-rgbd"


def test_predict_unknown_detector_is_a_usage_error(tmp_path):
    rgb, depth = write(tmp_path / "in", "0000", render([])[0])
    res = run_cli("predict", rgb, depth, "--detector", "maskrcnn", "-o", "-", "-q")
    assert res.exit_code == 2
    assert "unknown detector" in res.stderr


def test_batch_defaults_to_geometric(tmp_path):
    write(tmp_path / "in", "0000", render([Cylinder(0.0, 0.0, 0.035, 0.12)])[0])
    res = run_cli("batch", tmp_path / "in", "-o", tmp_path / "out", "-q", "--no-ply")
    assert res.exit_code == 0, res.stderr
    doc = json.loads((tmp_path / "out" / "0000.json").read_text())
    assert doc["inputs"]["segmenter"]["kind"] == "geometric"


def test_predictor_with_no_arguments_detects_by_itself():
    from spdpose.io.images import DepthImage
    from spdpose.pipeline.predictor import Frame, Predictor

    depth, _ = render([Cylinder(0.0, 0.0, 0.035, 0.12)])
    rgb = np.full(depth.shape + (3,), 90, np.uint8)
    frame = Frame(rgb, DepthImage(depth.astype(np.float64), "npy-float"), CAMERA)
    result = Predictor().predict(frame, seed=0)
    assert result.inputs["segmenter"]["kind"] == "geometric"
    assert result.model["name"] == "deformnet_lite"
    # No table: the fallback, said in the warnings.
    wall, _ = render([], table=False, wall_z=0.5)
    result = Predictor().predict(Frame(rgb, DepthImage(wall.astype(np.float64), "npy-float"),
                                       CAMERA), seed=0)
    assert NO_PLANE_WARNING in result.warnings


def test_predict_writes_the_detections_masks(tmp_path):
    from spdpose.io.nocs_files import read_instance_mask

    depth, ids = render([Cylinder(-0.1, 0.0, 0.035, 0.12), Cylinder(0.15, 0.05, 0.04, 0.10)])
    rgb, depth_png = write(tmp_path / "in", "0000", depth)
    out = tmp_path / "out"
    res = run_cli("predict", rgb, depth_png, "-o", out, "-q", "--overlay", "--write-masks",
                  "--no-ply")
    assert res.exit_code == 0, res.stderr
    doc = json.loads((out / "0000.json").read_text())
    written = read_instance_mask(out / "0000_mask.png")
    assert sorted(int(v) for v in np.unique(written) if 0 < v < 255) == sorted(
        o["instance_id"] for o in doc["objects"])
    assert (out / "0000_overlay.png").is_file()
    # The written masks are what predict reads back with --masks (same objects, same order).
    labels = tmp_path / "labels.json"
    labels.write_text(json.dumps({str(o["instance_id"]): o["category"] for o in doc["objects"]}))
    again = run_cli("predict", rgb, depth_png, "--masks", out / "0000_mask.png", "--labels",
                    labels, "-o", "-", "-q")
    assert again.exit_code == 0, again.stderr
    assert len(json.loads(again.stdout)["objects"]) == len(doc["objects"])


def test_batch_writes_the_same_masks_as_predict(tmp_path):
    depth, _ = render([Cylinder(-0.1, 0.0, 0.035, 0.12), Cylinder(0.15, 0.05, 0.04, 0.10)])
    rgb, depth_png = write(tmp_path / "in", "0000", depth)
    res = run_cli("predict", rgb, depth_png, "-o", tmp_path / "one", "-q", "--write-masks",
                  "--no-ply")
    assert res.exit_code == 0, res.stderr
    res = run_cli("batch", tmp_path / "in", "-o", tmp_path / "many", "-q", "--write-masks",
                  "--no-ply")
    assert res.exit_code == 0, res.stderr
    one = (tmp_path / "one" / "0000_mask.png").read_bytes()
    assert (tmp_path / "many" / "0000_mask.png").read_bytes() == one
    # without the option, batch writes none
    res = run_cli("batch", tmp_path / "in", "-o", tmp_path / "plain", "-q", "--no-ply")
    assert res.exit_code == 0, res.stderr
    assert not (tmp_path / "plain" / "0000_mask.png").exists()
