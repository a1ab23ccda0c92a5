"""End to end with a DeformNet-contract ONNX model, checked against an independent computation."""

import json

import cv2
import jsonschema
import numpy as np
import pytest

from spdpose.detect.detection import detections_from_files
from spdpose.geometry.align import ransac_umeyama
from spdpose.geometry.camera import PRESETS
from spdpose.io.outputs import read_ply_points
from spdpose.io.results import frame_schema
from spdpose.pipeline.deformnet import DeformNetSession
from spdpose.pipeline.predictor import Predictor, load_frame
from spdpose.pipeline.preprocess import prepare_instance

from ..cli_runner import run_cli
from ..onnx_models import build_tiny_deformnet, tiny_forward_numpy, tiny_priors


def test_session_reads_the_contract(tiny_model):
    s = DeformNetSession(tiny_model)
    assert s.categories == ["bottle", "bowl", "camera", "can", "laptop", "mug"]
    assert (s.crop_size, s.n_pts, s.nv_prior) == (32, 128, 64)
    np.testing.assert_array_equal(s.priors, tiny_priors(64))
    assert len(s.sha256) == 64


def test_session_output_matches_numpy(tiny_model):
    s = DeformNetSession(tiny_model)
    rng = np.random.default_rng(0)
    pts = (rng.normal(0, 0.05, (3, 128, 3)) + [0, 0, 0.8]).astype(np.float32)
    img = rng.normal(size=(3, 3, 32, 32)).astype(np.float32)
    choose = rng.integers(0, 32 * 32, (3, 128))
    cat = np.array([0, 3, 5])
    out = s.run(pts, img, choose, cat)
    nocs, shape = tiny_forward_numpy(pts, img, choose, cat)
    np.testing.assert_allclose(out.nocs, nocs, atol=1e-5)
    np.testing.assert_allclose(out.shape, shape, atol=1e-6)


def test_pipeline_equals_step_by_step_computation(tiny_model, box_scene):
    """The pipeline's poses equal those from the documented steps done by hand."""
    frame = load_frame(box_scene["rgb"], box_scene["depth"], PRESETS["real275"])
    dets = detections_from_files(box_scene["mask"], (480, 640), meta_path=box_scene["meta"])
    result = Predictor(tiny_model).predict(frame, dets, seed=3)
    rng = np.random.default_rng(3)
    preps = [prepare_instance(frame.rgb, frame.depth.metres, d.mask, d.bbox, frame.intrinsics, rng,
                              n_pts=128, crop_size=32)[0] for d in dets]
    cats = np.array([["bottle", "bowl", "camera", "can", "laptop", "mug"].index(d.category)
                     for d in dets])
    nocs, shape = tiny_forward_numpy(np.stack([p.points for p in preps]),
                                     np.stack([p.rgb for p in preps]),
                                     np.stack([p.choose for p in preps]), cats)
    for k, (p, obj) in enumerate(zip(preps, result.objects, strict=True)):
        _, first = np.unique(p.choose, return_index=True)
        fit = ransac_umeyama(nocs[k, first], p.points[first], rng)
        assert obj.status == ("ok" if fit.success else "fit_failed")
        np.testing.assert_allclose(obj.sRT, fit.transform.matrix, atol=1e-4)
        np.testing.assert_allclose(obj.nocs_size, 2 * np.abs(shape[k]).max(0), atol=1e-6)
        assert obj.n_points == p.n_valid


def test_cli_with_model_writes_valid_json_and_ply(tiny_model, box_scene, tmp_path):
    out = tmp_path / "out"
    res = run_cli("predict", box_scene["rgb"], box_scene["depth"], "--model", tiny_model,
                  "-o", out, "--ply-frame", "camera", "--overlay")
    assert res.exit_code == 0, res.stderr
    doc = json.loads((out / "0000.json").read_text())
    jsonschema.validate(doc, frame_schema())
    assert doc["model"]["kind"] == "deformnet" and doc["model"]["name"] == "tiny-test"
    assert set(doc["timings_ms"]) >= {"read", "preprocess", "network", "fit", "total"}
    for obj in doc["objects"]:
        ply = out / obj["reconstruction"]
        pts = read_ply_points(ply)
        assert pts.shape == (64, 3)
        # camera frame: the reconstruction sits around the object's translation
        srt = np.array(obj["sRT"])
        back = (pts - srt[:3, 3]) @ np.linalg.inv(srt[:3, :3]).T
        assert np.abs(back).max() < 0.8
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["0000.json", "0000_overlay.png"] + [o["reconstruction"] for o in doc["objects"]])


def test_nocs_frame_ply_is_the_reconstruction(tiny_model, box_scene, tmp_path):
    run_cli("predict", box_scene["rgb"], box_scene["depth"], "--model", tiny_model, "-o", tmp_path)
    doc = json.loads((tmp_path / "0000.json").read_text())
    obj = doc["objects"][0]
    pts = read_ply_points(tmp_path / obj["reconstruction"])
    np.testing.assert_allclose(2 * np.abs(pts).max(0), obj["nocs_size"], rtol=1e-6)


def test_too_few_points_gets_identity_and_prior_size(tiny_model, tmp_path):
    rgb = np.zeros((60, 80, 3), np.uint8)
    depth = np.full((60, 80), 700, np.uint16)
    mask = np.full((60, 80), 255, np.uint8)
    mask[10:15, 10:16] = 1  # 30 pixels
    for name, img in (("f_color.png", rgb), ("f_depth.png", depth), ("f_mask.png", mask)):
        cv2.imwrite(str(tmp_path / name), img)
    (tmp_path / "labels.json").write_text('{"1": {"category": "bowl", "score": 0.7}}')
    res = run_cli("predict", tmp_path / "f_color.png", tmp_path / "f_depth.png", "--fx", 100,
                  "--fy", 100, "--cx", 40, "--cy", 30, "--labels", tmp_path / "labels.json",
                  "--model", tiny_model, "-o", "-")
    assert res.exit_code == 0, res.stderr
    obj = json.loads(res.stdout)["objects"][0]
    assert obj["status"] == "too_few_points" and obj["n_points"] == 30
    assert obj["score"] == 0.7 and obj["bbox"] == [10, 10, 16, 15]
    assert obj["sRT"] == np.eye(4).tolist()
    np.testing.assert_allclose(obj["nocs_size"], 2 * np.abs(tiny_priors(64)[1]).max(0), rtol=1e-6)


def test_model_seed_reproducible_bytes(tiny_model, box_scene, tmp_path):
    files = []
    for k in range(2):
        run_cli("predict", box_scene["rgb"], box_scene["depth"], "--model", tiny_model,
                "-o", tmp_path / str(k), "--no-timings", "--seed", "9")
        files.append({p.name: p.read_bytes() for p in (tmp_path / str(k)).iterdir()})
    assert files[0] == files[1]


@pytest.mark.parametrize("change, message", [
    ({"kind": "segmenter"}, "not a DeformNet model: it is an spdpose 'segmenter' model"),
    ({"metadata": {"spdpose.priors": None}}, "metadata lacks spdpose.priors"),
    ({"metadata": {"spdpose.contract": "7"}}, "newer than this spdpose supports"),
    ({"metadata": {"spdpose.nv_prior": "65"}}, "malformed DeformNet metadata"),
])
def test_wrong_models_are_refused(tmp_path, change, message):
    from spdpose.errors import InputError

    path = build_tiny_deformnet(tmp_path / "m.onnx", **change)
    with pytest.raises(InputError, match=message):
        DeformNetSession(path)


def test_assignment_product_equals_softmax_then_product():
    """The fused product equals softmax(A) @ M computed step by step in float64, also for
    logits far outside exp's float32 range (the row maximum is subtracted first)."""
    from spdpose.pipeline.deformnet import assignment_product

    rng = np.random.default_rng(4)
    for scale in (1.0, 40.0, 500.0):
        logits = (rng.normal(0, scale, (3, 50, 70))).astype(np.float32)
        shape = rng.uniform(-0.4, 0.4, (3, 70, 3)).astype(np.float32)
        z = logits.astype(np.float64)
        p = np.exp(z - z.max(axis=2, keepdims=True))
        expected = (p / p.sum(axis=2, keepdims=True)) @ shape.astype(np.float64)
        got = assignment_product(logits.copy(), shape)
        assert got.dtype == np.float32 and got.shape == (3, 50, 3)
        assert np.isfinite(got).all()
        np.testing.assert_allclose(got, expected, atol=2e-6)
