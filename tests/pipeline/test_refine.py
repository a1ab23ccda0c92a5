"""Pose refinement after RANSAC-Umeyama (spdpose.pipeline.refine) and its place in the pipeline."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import open3d as o3d
import pytest

from spdpose.categories import category_of
from spdpose.detect.detection import Detection, detections_from_files
from spdpose.errors import InputError
from spdpose.evaluation.gt_masks import masks_from_boxes
from spdpose.evaluation.per_object import object_errors
from spdpose.evaluation.readers import document_instances, nocs_label_instances
from spdpose.geometry.align import Similarity
from spdpose.geometry.camera import Intrinsics, backproject, preset, project
from spdpose.geometry.rotations import rotation_angle_deg
from spdpose.io.nocs_files import read_nocs_map
from spdpose.io.results import frame_schema
from spdpose.io.safe_pickle import load_pickle
from spdpose.models import default_deformnet
from spdpose.pipeline.predictor import Predictor, load_frame
from spdpose.pipeline.preprocess import Window, mask_bbox
from spdpose.pipeline.refine import _fit, free_space_violation, instance_points, refine_pose
from spdpose.pipeline.refine_options import RefineSettings, refine_settings
from tests.cli_runner import run_cli
from tests.conftest import shared_data
from tests.scenes import Box, render, rotation_xyz

ROOT = Path(__file__).resolve().parents[2]
FRAME = ROOT / "examples" / "frame"
INTR = preset("real275")
EXTENT = np.array([0.5, 0.3, 0.8]) / np.linalg.norm([0.5, 0.3, 0.8])  # NOCS box, diagonal 1


def box_surface(extent: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) points uniform by area on the surface of a centred box of ``extent``."""
    rng = np.random.default_rng(seed)
    half = extent / 2.0
    areas = np.array([extent[1] * extent[2], extent[0] * extent[2], extent[0] * extent[1]])
    axis = rng.choice(3, size=n, p=areas / areas.sum())
    pts = rng.uniform(-half, half, size=(n, 3))
    pts[np.arange(n), axis] = np.where(rng.random(n) < 0.5, -1.0, 1.0) * half[axis]
    return pts


def axis_angle(axis, degrees: float) -> np.ndarray:
    """Rotation of ``degrees`` about ``axis`` (Rodrigues)."""
    k = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    a = np.radians(degrees)
    return np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * kx @ kx


@pytest.fixture(scope="module")
def box_view():
    """A box 12 x 7 x 19 cm at 75 cm, seen from one side: depth, mask, true pose, model."""
    truth = Similarity(0.25, rotation_xyz(25, 40, 10), np.array([0.03, 0.02, 0.75]))
    box = Box("can", EXTENT, truth.scale, truth.rotation, truth.translation)
    depth, _, ids = render([box], INTR, 480, 640)
    return {"depth": depth, "mask": ids == 1, "truth": truth,
            "model": box_surface(EXTENT, 1024)}


def perturbed(truth: Similarity, degrees: float, shift: np.ndarray) -> Similarity:
    """The truth turned about its own centre and moved."""
    return Similarity(truth.scale, axis_angle([1.0, 1.0, 0.3], degrees) @ truth.rotation,
                      truth.translation + shift)


def test_a_perturbed_pose_is_recovered(box_view):
    points = instance_points(box_view["mask"], box_view["depth"], INTR, erode_px=1)
    start = perturbed(box_view["truth"], 6.0, np.array([0.01, -0.006, 0.008]))
    res = refine_pose(points, box_view["model"], start, box_view["depth"], INTR,
                      RefineSettings(), np.random.default_rng(0))
    assert res.accepted and res.reason == "improved"
    # The measure is bounded below by the model's own point spacing (about 1 cm here), so it
    # falls less than the pose error does.
    assert res.fit_after_m < 0.9 * res.fit_before_m
    assert rotation_angle_deg(res.transform.rotation, box_view["truth"].rotation) < 1.5  # from 6
    assert np.linalg.norm(res.transform.translation - box_view["truth"].translation) < 0.002
    assert res.transform.scale == start.scale  # rigid: the scale is RANSAC's
    assert res.rotation_change_deg == pytest.approx(6.0, abs=1.0)
    # coarse to fine: max(0.08 x 0.25 m, 12 mm) = 20 mm, then max(0.03 x 0.25 m, 6 mm) = 7.5 mm
    assert [s["distance_m"] for s in res.stages] == pytest.approx([0.02, 0.0075])


def test_points_of_another_object_are_rejected(box_view):
    # The model is placed 15 cm to the side of the points it is given: nothing of it is near
    # them, so no pose explains them better and the RANSAC pose must stay as it was.
    points = instance_points(box_view["mask"], box_view["depth"], INTR, erode_px=1)
    t = box_view["truth"]
    elsewhere = Similarity(t.scale, t.rotation, t.translation + np.array([0.15, 0.0, 0.0]))
    res = refine_pose(points, box_view["model"], elsewhere, box_view["depth"], INTR,
                      RefineSettings(), np.random.default_rng(0))
    assert not res.accepted
    assert res.reason in ("no better fit", "too few inliers")
    assert res.transform is elsewhere


def test_a_larger_object_is_rejected_by_the_scale_bound(box_view):
    # The points are of a box 1.4 times as large: icp-scale would grow the model's scale by
    # about 40 %, beyond the 15 % bound.
    big = Box("can", EXTENT, 0.35, box_view["truth"].rotation, box_view["truth"].translation)
    depth, _, ids = render([big], INTR, 480, 640)
    points = instance_points(ids == 1, depth, INTR, erode_px=1)
    res = refine_pose(points, box_view["model"], box_view["truth"], depth, INTR,
                      RefineSettings(method="icp-scale"), np.random.default_rng(0))
    assert not res.accepted
    assert res.reason == "scale changed too much"
    assert 0.25 < res.scale_change < 0.5


def test_the_fit_measure_equals_a_brute_force_computation():
    rng = np.random.default_rng(3)
    model = rng.uniform(-0.05, 0.05, size=(300, 3))
    points = rng.uniform(-0.06, 0.06, size=(200, 3))
    step = np.eye(4)
    step[:3, :3], step[:3, 3] = axis_angle([0, 1, 0], 10.0), [0.004, 0.0, -0.003]
    tau = 0.01
    reg = o3d.pipelines.registration
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    evaluation = reg.evaluate_registration(
        cloud, o3d.geometry.PointCloud(o3d.utility.Vector3dVector(model)), tau, step)
    moved = points @ step[:3, :3].T + step[:3, 3]
    d = np.sqrt(((moved[:, None, :] - model[None, :, :]) ** 2).sum(-1)).min(axis=1)
    rms, inliers = _fit(points, model, step, evaluation, tau)
    assert rms == pytest.approx(np.sqrt(np.mean(np.minimum(d, tau) ** 2)), rel=1e-9)
    assert inliers == pytest.approx(np.mean(d < tau))


def test_free_space_counts_model_points_in_front_of_the_measured_surface():
    intr = Intrinsics(100.0, 100.0, 10.0, 10.0)
    depth = np.ones((20, 20))
    depth[:, 15:] = 0.0  # no depth on the right: those points say nothing
    model = np.array([
        [0.0, 0.0, 0.9],      # 10 cm in front of the wall at 1 m: the camera saw through it
        [0.0, 0.0, 0.99],     # within the 2 cm margin
        [0.01, 0.0, 1.2],     # behind the wall: occluded
        [0.01, 0.01, 0.95],   # in front: seen through
        [0.07, 0.0, 1.0],     # column 17: no depth there
        [1.0, 0.0, 1.0],      # outside the image
    ])
    # 2 violations among the 4 points that land on pixels with depth
    assert free_space_violation(model, depth, intr, 0.02) == pytest.approx(0.5)


def test_instance_points_erode_the_mask_and_respect_the_window():
    depth = np.full((40, 40), 0.8)
    mask = np.zeros((40, 40), bool)
    mask[10:30, 12:28] = True
    full = instance_points(mask, depth, INTR, erode_px=0)
    assert full.shape[0] == 20 * 16
    rows, cols = np.nonzero(mask)
    np.testing.assert_array_equal(full, backproject(depth, INTR, rows, cols))
    eroded = instance_points(mask, depth, INTR, erode_px=1)
    assert eroded.shape[0] == 18 * 14  # a one-pixel ring less
    window = Window(5, 35, 8, 38)
    np.testing.assert_array_equal(instance_points(mask, depth, INTR, erode_px=1, window=window),
                                  eroded)
    thin = np.zeros((40, 40), bool)
    thin[20, 5:40] = True  # a one-pixel line erodes to nothing: it is kept as it is
    assert instance_points(thin, depth, INTR, erode_px=1).shape[0] == 35


def test_unknown_refine_method_is_an_input_error():
    with pytest.raises(InputError, match="--refine"):
        refine_settings("lm")
    assert refine_settings("none") is None
    assert refine_settings("icp-scale").method == "icp-scale"


def _cli_doc(*extra: str) -> dict:
    # The golden document was written with the bundled segmenter's detections.
    res = run_cli("predict", FRAME / "0007_color.png", FRAME / "0007_depth.png", "-o", "-",
                  "--no-timings", "--detector", "segmenter", *extra)
    assert res.exit_code == 0, res.stderr
    return json.loads(res.stdout)


def _same(a, b, path: str = "") -> None:
    """Documents equal: every key, string and integer exactly, floats to 1e-6 (relative or
    absolute: a micrometre, a micro-radian), as the network's float32 sums differ in the last
    bits between onnxruntime and numpy releases."""
    assert type(a) is type(b) or {type(a), type(b)} <= {int, float}, path
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{path}[{k}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-6, abs=1e-6), path
    else:
        assert a == b, path


def test_refine_none_reproduces_the_paper_pipeline_exactly():
    # The objects that the pipeline wrote before refinement existed (same frame, models, seed):
    # the same instances, points, categories and boxes, the same poses up to float rounding.
    golden = json.loads((ROOT / "tests/data/example_0007_before_refinement.json").read_text())
    doc = _cli_doc("--refine", "none")
    assert doc["refine"] == "none"
    assert all(o.pop("refinement") is None for o in doc["objects"])
    _same(doc["objects"], golden["objects"])


def test_refined_documents_record_what_refinement_did():
    doc = _cli_doc("--refine", "icp")
    jsonschema.validate(doc, frame_schema())
    assert doc["refine"] == "icp"
    paper = _cli_doc("--refine", "none")["objects"]
    for obj, before in zip(doc["objects"], paper, strict=True):
        ref = obj["refinement"]
        assert ref["method"] == "icp" and ref["n_points"] > 0
        if ref["accepted"]:
            assert ref["fit_after_m"] < ref["fit_before_m"]
            assert obj["rotation"] != before["rotation"]
            assert obj["scale"] == before["scale"]  # rigid
        else:
            assert obj["rotation"] == before["rotation"]


def test_nocs_maps_are_not_refined(box_scene):
    # Exact correspondences have nothing to gain, and no reconstruction to refine against.
    frame = load_frame(box_scene["rgb"], box_scene["depth"], INTR)
    dets = detections_from_files(box_scene["mask"], (frame.height, frame.width),
                                 meta_path=box_scene["meta"])
    nocs = read_nocs_map(box_scene["coord"])
    plain = Predictor(None, refine="none").predict(frame, dets, nocs_map=nocs, seed=1)
    refined = Predictor(None, refine="icp").predict(frame, dets, nocs_map=nocs, seed=1)
    assert refined.refine == "icp"
    for a, b in zip(plain.objects, refined.objects, strict=True):
        assert b.refinement is None
        np.testing.assert_array_equal(a.rotation, b.rotation)
        np.testing.assert_array_equal(a.translation, b.translation)


def test_cli_refuses_an_unknown_refine_method():
    res = run_cli("predict", FRAME / "0007_color.png", FRAME / "0007_depth.png", "-o", "-",
                  "--refine", "lm")
    assert res.exit_code == 2
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "--refine" in lines[0] and "lm" in lines[0]


def test_on_the_real_frame_with_ground_truth_refinement_is_not_worse():
    # REAL275 scene 5 frame 1, masks from its ground-truth boxes (benchmarks/real_frames.py
    # gives the whole table): the median rotation error does not grow with refinement, and the
    # bowl and the bottles, whose poses the network gets roughly right, end within 15 degrees.
    folder = shared_data("real", "real275-scene5-0001")
    frame = load_frame(folder / "0001_color.png", folder / "0001_depth.png", INTR)
    label = load_pickle(folder / "0001_label.pkl")
    gt = nocs_label_instances(label, "label")
    ids = masks_from_boxes(frame.depth.metres, INTR, label["poses"], label["size"])
    dets = [Detection(k + 1, category_of(int(c)), 1.0, ids == k + 1, mask_bbox(ids == k + 1))
            for k, c in enumerate(label["class_ids"])]
    errors = {}
    for refine in ("none", "icp"):
        doc = Predictor(default_deformnet(), refine=refine).predict(frame, dets, seed=0)
        errors[refine] = object_errors(document_instances(doc.to_dict(), refine), gt)
    assert all(e.matched for e in errors["icp"])
    assert (np.median([e.degrees for e in errors["icp"]])
            <= np.median([e.degrees for e in errors["none"]]))
    for e in errors["icp"]:
        if e.category in ("bowl", "bottle"):
            assert e.degrees < 15.0 and e.shift_cm < 2.0, e


def bowl_shell(n: int, seed: int = 0) -> np.ndarray:
    """(n, 3) NOCS points of a bowl: the lower half of a sphere's surface, its opening up (+y),
    centred on its box (y from -0.25 to 0.25)."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(4 * n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d = d[d[:, 1] < 0][:n]
    return 0.5 * d + np.array([0.0, 0.25, 0.0])


def seen_from_camera(posed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What a camera at the origin sees of posed model points (Open3D's hidden point removal)
    and their depth map (each pixel the nearest point; 0 elsewhere)."""
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(posed))
    _, kept = cloud.hidden_point_removal(np.zeros(3), 100.0 * np.linalg.norm(posed, axis=1).max())
    seen = posed[np.asarray(kept)]
    depth = np.zeros((480, 640))
    u, v = np.round(project(seen, INTR)).astype(int).T
    order = np.argsort(-seen[:, 2])  # the nearest point written last
    depth[v[order], u[order]] = seen[order, 2]
    return seen, depth


def y_axis_error(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between the y axes of two rotations, degrees (a bowl's symmetric rotation error)."""
    return float(np.degrees(np.arccos(np.clip(a[:, 1] @ b[:, 1], -1.0, 1.0))))


@pytest.mark.parametrize("upside_down_truth", [True, False])
def test_a_bowl_upside_down_is_turned_over(upside_down_truth):
    # A bowl 16 cm across, 60 cm in front of a camera that looks down on it at 40 degrees. The
    # network reconstructs a bowl lying upside down the right way up, so RANSAC's pose is 180
    # degrees off: refined from the pose turned over as well, the dome the camera sees fits
    # the turned model and the pose comes out right; a bowl standing upright stays upright.
    model = bowl_shell(2000)
    down = np.diag([1.0, -1.0, -1.0]) if upside_down_truth else np.eye(3)
    tilt = axis_angle([1.0, 0.0, 0.0], -130.0)  # camera y points down: the bowl's up is -y
    truth = Similarity(0.16, tilt @ down, np.array([0.02, 0.01, 0.6]))
    points, depth = seen_from_camera(truth.apply(model))
    start = Similarity(truth.scale, axis_angle([0.2, 0.3, 1.0], 4.0) @ tilt, truth.translation)
    off = y_axis_error(start.rotation, truth.rotation)
    assert off == pytest.approx(180.0 if upside_down_truth else 0.0, abs=5.0)
    res = refine_pose(points, model, start, depth, INTR, RefineSettings(),
                      np.random.default_rng(0), flip=True)
    assert res.flipped == upside_down_truth
    assert res.accepted and y_axis_error(res.transform.rotation, truth.rotation) < 3.0
    plain = refine_pose(points, model, start, depth, INTR, RefineSettings(),
                        np.random.default_rng(0))
    assert not plain.flipped
    if upside_down_truth:
        assert y_axis_error(plain.transform.rotation, truth.rotation) > 150.0
