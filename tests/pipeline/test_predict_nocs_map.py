"""End to end with --nocs-map on an exactly rendered scene of known poses."""

import json

import jsonschema
import numpy as np
import pytest

from spdpose.categories import SYMMETRIC
from spdpose.geometry.rotations import axis_angle_deg, rotation_angle_deg
from spdpose.io.results import frame_schema

from ..cli_runner import run_cli


@pytest.fixture(scope="module")
def nocs_result(box_scene, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    res = run_cli("predict", box_scene["rgb"], box_scene["depth"], "--nocs-map",
                  box_scene["coord"], "-o", out, "--overlay")
    assert res.exit_code == 0, res.stderr
    return out, json.loads((out / "0000.json").read_text())


def test_every_pose_is_recovered(box_scene, nocs_result):
    _, doc = nocs_result
    assert [o["instance_id"] for o in doc["objects"]] == [1, 2, 3, 4]
    for obj, box in zip(doc["objects"], box_scene["boxes"], strict=True):
        assert obj["category"] == box.category and obj["status"] == "ok"
        rot = np.array(obj["rotation"])
        err = (axis_angle_deg(rot, box.rotation) if box.category in SYMMETRIC
               else rotation_angle_deg(rot, box.rotation))
        assert err < 1.0, (box.category, err)
        assert np.linalg.norm(np.array(obj["translation"]) - box.translation) < 0.005
        assert abs(obj["scale"] / box.scale - 1) < 0.01
        # sizes from the observed NOCS points: never larger than the box (+ quantisation)
        assert np.all(np.array(obj["nocs_size"]) <= box.extent + 2 / 255)


def test_document_validates_and_is_consistent(nocs_result):
    out, doc = nocs_result
    jsonschema.validate(doc, frame_schema())
    assert doc["model"]["kind"] == "nocs-map"
    assert doc["intrinsics"]["source"].startswith("file:")
    for obj in doc["objects"]:
        srt = np.array(obj["sRT"])
        np.testing.assert_allclose(srt[:3, :3], obj["scale"] * np.array(obj["rotation"]))
        np.testing.assert_allclose(srt[:3, 3], obj["translation"])
        np.testing.assert_allclose(obj["size"], obj["scale"] * np.array(obj["nocs_size"]))
        w, x, y, z = obj["quaternion"]
        r = np.array(obj["rotation"])
        assert w == pytest.approx(np.sqrt(1 + np.trace(r)) / 2, abs=1e-9)
        assert obj["reconstruction"] is None  # no network, no reconstruction
    assert (out / "0000_overlay.png").stat().st_size > 0


def test_stdout_mode_prints_only_the_document(box_scene):
    res = run_cli("predict", box_scene["rgb"], box_scene["depth"], "--nocs-map",
                  box_scene["coord"], "-o", "-")
    assert res.exit_code == 0
    doc = json.loads(res.stdout)
    assert len(doc["objects"]) == 4
    assert "using masks" in res.stderr


def test_same_seed_same_bytes(box_scene, tmp_path):
    docs = []
    for k in range(2):
        run_cli("predict", box_scene["rgb"], box_scene["depth"], "--nocs-map", box_scene["coord"],
                "-o", tmp_path / str(k), "--no-timings", "--seed", "5")
        docs.append((tmp_path / str(k) / "0000.json").read_bytes())
    assert docs[0] == docs[1]


def test_implausible_sizes_are_warned_about_and_nothing_else_changes(box_scene, nocs_result):
    # The same frame with the depth read in centimetres-as-millimetres (--depth-scale 100 makes
    # every distance 10x): every box is 10x too large, far beyond any real object of its
    # category, and each gets one warning; the poses are the same up to that scale.
    _, doc = nocs_result
    assert not any("box diagonal" in w for w in doc["warnings"])
    res = run_cli("predict", box_scene["rgb"], box_scene["depth"], "--nocs-map",
                  box_scene["coord"], "--depth-scale", "100", "-o", "-")
    assert res.exit_code == 0, res.stderr
    scaled = json.loads(res.stdout)
    warned = [w for w in scaled["warnings"] if "box diagonal" in w]
    assert len(warned) == len(scaled["objects"]) == 4
    for w, obj, before in zip(warned, scaled["objects"], doc["objects"], strict=True):
        assert w.startswith(f"object {obj['instance_id']} ({obj['category']}): ")
        np.testing.assert_allclose(obj["size"], 10 * np.array(before["size"]), rtol=1e-3)
        np.testing.assert_allclose(obj["rotation"], before["rotation"], atol=1e-3)


def test_plausible_diagonals_are_the_synthetic_ranges_widened():
    from spdpose.categories import PLAUSIBLE_DIAGONAL_M, implausible_size
    from spdpose.synth.scene import SCALE_RANGE_M

    for cat, (low, high) in SCALE_RANGE_M.items():
        assert PLAUSIBLE_DIAGONAL_M[cat] == pytest.approx((low / 2, 2 * high))
    # a 30 x 20 x 25 cm laptop is fine; a 1.09 x 0.89 x 1.26 m one (diagonal 1.89) is not
    assert implausible_size("laptop", (0.30, 0.20, 0.25)) is None
    why = implausible_size("laptop", (1.09, 0.89, 1.26))
    assert why is not None and "1.89 m" in why and "0.17-1.10 m" in why
    assert implausible_size("mug", (0.02, 0.02, 0.02)) is not None  # diagonal 3.5 cm
