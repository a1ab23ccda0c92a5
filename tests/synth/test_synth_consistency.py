"""Generated frames agree with their labels: pose from NOCS map + depth, sizes, ids."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spdpose.categories import CATEGORIES
from spdpose.geometry.camera import preset
from spdpose.io.nocs_files import instance_ids, read_instance_mask, read_meta
from spdpose.synth import GeneratorConfig, generate_scenes, render_frame
from spdpose.synth.render import Renderer
from spdpose.synth.verify import check_frame

FRAMES = 4


@pytest.fixture(scope="module")
def exact_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("exact")
    generate_scenes(out, GeneratorConfig(preset("camera25"), seed=3, sensor=None), FRAMES)
    return out


@pytest.fixture(scope="module")
def sensor_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("sensor")
    generate_scenes(out, GeneratorConfig(preset("real275"), seed=4), FRAMES)
    return out


def _checks(folder):
    rng = np.random.default_rng(0)
    return [c for i in range(FRAMES) for c in check_frame(folder, i, rng)]


def test_exact_mode_recovers_label_pose(exact_set):
    checks = _checks(exact_set)
    assert len(checks) >= FRAMES
    for c in checks:
        assert c.rotation_error_deg < 0.2, c
        assert c.translation_error_m < 0.002, c
        assert c.scale_error_rel < 0.01, c


def test_sensor_model_stays_close(sensor_set):
    checks = _checks(sensor_set)
    rot = np.median([c.rotation_error_deg for c in checks])
    tra = np.median([c.translation_error_m for c in checks])
    assert rot < 2.0 and tra < 0.01, (rot, tra)


def test_sensor_model_adds_noise_and_holes(exact_set, sensor_set):
    import cv2

    d = cv2.imread(str(sensor_set / "0000_depth.png"), cv2.IMREAD_UNCHANGED)
    assert d.dtype == np.uint16 and d.ndim == 2
    assert 0.001 < (d == 0).mean() < 0.5  # some holes, mostly valid


def test_ids_agree_between_mask_meta_and_label(exact_set):
    for i in range(FRAMES):
        stem = exact_set / f"{i:04d}"
        label = json.loads((exact_set / f"{i:04d}_label.json").read_text())
        mask = read_instance_mask(f"{stem}_mask.png")
        meta = read_meta(f"{stem}_meta.txt")
        ids = [x["instance_id"] for x in label["instances"]]
        assert ids == list(range(1, len(ids) + 1))
        assert instance_ids(mask) == ids == [e.instance_id for e in meta]
        for inst, entry in zip(label["instances"], meta, strict=True):
            assert entry.class_id == CATEGORIES.index(inst["category"]) + 1 == inst["class_id"]
            rows, cols = np.nonzero(mask == inst["instance_id"])
            assert inst["bbox"] == [rows.min(), cols.min(), rows.max() + 1, cols.max() + 1]
            assert inst["visible_pixels"] == rows.size
        raw = __import__("cv2").imread(f"{stem}_mask.png", -1)
        assert raw.shape[2] == 3 and raw.dtype == np.uint8


def test_label_sizes_match_the_meshes():
    config = GeneratorConfig(preset("camera25"), 320, 240, seed=9, sensor=None)
    renderer = Renderer(preset("camera25"), 320, 240)
    frame = render_frame(0, config, renderer)
    models = {it.shape.model_id: it for it in frame.scene.items if it.kind == "object"}
    assert frame.label["instances"]
    for inst in frame.label["instances"]:
        it = models[inst["model_id"]]
        extent = np.ptp(it.mesh.vertices, axis=0)
        np.testing.assert_allclose(inst["nocs_extent"], extent, rtol=1e-8)
        np.testing.assert_allclose(inst["size"], inst["scale"] * extent, rtol=1e-8)
        assert np.linalg.norm(inst["nocs_extent"]) == pytest.approx(1.0, abs=1e-8)
        srt = np.asarray(inst["sRT"])
        np.testing.assert_allclose(srt[:3, :3], inst["scale"] * np.asarray(inst["rotation"]),
                                   atol=1e-8)
        np.testing.assert_allclose(srt[:3, 3], inst["translation"], atol=1e-8)
        r = np.asarray(inst["rotation"])
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-7)
        # the metric box in the camera frame
        cam = it.scale * it.mesh.vertices @ it.rotation.T + it.translation
        np.testing.assert_allclose(np.linalg.norm(np.ptp(cam @ r, axis=0)),
                                   np.linalg.norm(inst["size"]), rtol=1e-6)


def test_label_document_fields(exact_set):
    label = json.loads((exact_set / "0000_label.json").read_text())
    assert label["format"] == "spdpose-synth-label/1"
    assert label["seed"] == 3 and label["frame"] == 0
    assert (label["width"], label["height"]) == (640, 480)
    assert label["intrinsics"]["fx"] == 577.5
    assert label["sensor_model"] is False
    for inst in label["instances"]:
        assert inst["handle_visibility"] in (0, 1)
        if inst["category"] != "mug":
            assert inst["handle_visibility"] == 1
    intr = json.loads((exact_set / "intrinsics.json").read_text())
    assert intr == {"fx": 577.5, "fy": 577.5, "cx": 319.5, "cy": 239.5, "width": 640,
                    "height": 480}


def test_committed_examples_are_consistent():
    from pathlib import Path

    folder = Path(__file__).resolve().parents[2] / "examples" / "synth"
    if not (folder / "0000_label.json").is_file():
        pytest.skip("examples/synth is absent")
    rng = np.random.default_rng(0)
    checks = [c for i in range(3) for c in check_frame(folder, i, rng)]
    assert checks
    assert np.median([c.rotation_error_deg for c in checks]) < 2.0
    assert np.median([c.translation_error_m for c in checks]) < 0.01
    label = json.loads((folder / "0000_label.json").read_text())
    assert label["sensor_model"] is True and (label["width"], label["height"]) == (640, 480)
