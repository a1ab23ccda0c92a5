"""Degenerate scenes give valid documents (schema spdpose.frame/1), with NOCS maps and with a
network: no objects, an object cut by the image border, an object with one valid pixel, all
objects fully occluded, an object without depth, two overlapping masks."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest

from spdpose.detect.files import rle_encode
from spdpose.geometry.camera import PRESETS
from spdpose.io.nocs_files import read_instance_mask
from spdpose.io.results import frame_schema

from ..cli_runner import run_cli
from ..scenes import Box, rotation_xyz, unit_extent, write_frame

VALIDATOR = jsonschema.Draft202012Validator(frame_schema())


def _run(frame: dict, mode: str, model: Path, extra: list) -> dict:
    args = ["--nocs-map", frame["coord"]] if mode == "nocs-map" else ["--model", model]
    res = run_cli("predict", frame["rgb"], frame["depth"], *args, *extra, "-o", "-",
                  "--no-timings")
    assert res.exit_code == 0, res.stderr
    assert "Traceback" not in res.stderr
    doc = json.loads(res.stdout)
    VALIDATOR.validate(doc)
    return doc


def _blank_mask(frame: dict) -> None:
    cv2.imwrite(str(frame["mask"]), np.full((480, 640, 3), 255, np.uint8))


MODES = ["nocs-map", "model"]


@pytest.mark.parametrize("mode", MODES)
def test_no_objects(frame, tiny_model, mode):
    _blank_mask(frame)
    frame["meta"].write_text("1 0 table\n")
    doc = _run(frame, mode, tiny_model, [])
    assert doc["objects"] == [] and doc["warnings"] == ["no detections in this frame"]


@pytest.mark.parametrize("mode", MODES)
def test_only_background_objects(frame, tiny_model, mode):
    frame["meta"].write_text("1 0 a\n2 0 b\n3 0 c\n4 0 d\n")
    doc = _run(frame, mode, tiny_model, [])
    assert doc["objects"] == [] and doc["warnings"] == ["no detections in this frame"]


@pytest.mark.parametrize("mode", MODES)
def test_all_objects_fully_occluded(frame, tiny_model, mode):
    _blank_mask(frame)  # the meta file still lists the four objects
    doc = _run(frame, mode, tiny_model, [])
    assert doc["objects"] == [] and doc["warnings"] == ["no detections in this frame"]


@pytest.mark.parametrize("mode", MODES)
def test_object_at_the_image_border(tmp_path, tiny_model, mode):
    boxes = [Box("mug", unit_extent(0.6, 0.7, 0.5), 0.14, rotation_xyz(-50, -30, 5),
                 np.array([-0.42, 0.0, 0.8])),
             Box("can", unit_extent(0.5, 0.8, 0.5), 0.15, rotation_xyz(-40, 20, 0),
                 np.array([0.05, 0.27, 0.8]))]
    frame = write_frame(tmp_path / "border", "0000", boxes, PRESETS["real275"])
    doc = _run(frame, mode, tiny_model, [])
    mug, can = doc["objects"]
    assert mug["bbox"][0] == 0 and can["bbox"][3] == 480  # cut by the left and bottom borders
    assert mug["status"] == can["status"] == "ok"
    if mode == "nocs-map":  # exact correspondences: the pose of the cut object is still right
        np.testing.assert_allclose(mug["translation"], [-0.42, 0.0, 0.8], atol=0.01)


@pytest.mark.parametrize("mode", MODES)
def test_object_with_one_valid_pixel(frame, tiny_model, mode):
    ids = read_instance_mask(frame["mask"])
    depth = cv2.imread(str(frame["depth"]), cv2.IMREAD_UNCHANGED)
    rows, cols = np.nonzero((ids == 1) & (depth > 0))
    mask = np.full((480, 640, 3), 255, np.uint8)
    mask[rows[0], cols[0], 2] = 1
    mask[ids == 2, 2] = 2
    cv2.imwrite(str(frame["mask"]), mask)
    frame["meta"].write_text("1 5 laptop\n2 6 mug\n")
    doc = _run(frame, mode, tiny_model, [])
    one, mug = doc["objects"]
    assert one["n_points"] == 1 and one["status"] == "too_few_points"
    assert one["rotation"] == np.eye(3).tolist() and one["translation"] == [0, 0, 0]
    assert one["bbox"] == [int(cols[0]), int(rows[0]), int(cols[0]) + 1, int(rows[0]) + 1]
    assert mug["status"] == "ok"


@pytest.mark.parametrize("mode", MODES)
def test_object_without_depth(frame, tiny_model, mode):
    ids = read_instance_mask(frame["mask"])
    depth = cv2.imread(str(frame["depth"]), cv2.IMREAD_UNCHANGED)
    depth[ids == 3] = 0
    cv2.imwrite(str(frame["depth"]), depth)
    doc = _run(frame, mode, tiny_model, [])
    statuses = {o["instance_id"]: (o["status"], o["n_points"]) for o in doc["objects"]}
    assert statuses[3] == ("too_few_points", 0)
    assert [statuses[k][0] for k in (1, 2, 4)] == ["ok"] * 3


@pytest.mark.parametrize("mode", MODES)
def test_two_overlapping_masks(frame, tmp_path, tiny_model, mode):
    ids = read_instance_mask(frame["mask"])
    laptop, both = ids == 1, (ids == 1) | (ids == 2)
    dets = tmp_path / "dets.json"
    dets.write_text(json.dumps({"detections": [
        {"category": "laptop", "score": 0.9, "mask": rle_encode(laptop), "instance_id": 1},
        {"category": "mug", "score": 0.8, "mask": rle_encode(both), "instance_id": 2}]}))
    doc = _run(frame, mode, tiny_model, ["--detections", dets])
    a, b = doc["objects"]
    assert (a["category"], b["category"]) == ("laptop", "mug")
    assert b["n_points"] > a["n_points"] > 0
    assert a["status"] == "ok" and b["status"] in ("ok", "fit_failed")
