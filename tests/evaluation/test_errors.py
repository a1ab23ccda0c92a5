"""The error breakdown of matched pairs (``spdpose evaluate --errors``), on known answers."""

from __future__ import annotations

import json

import numpy as np
import pytest

from spdpose.evaluation import Thresholds, evaluate_with_errors
from spdpose.evaluation.ap import match_iou, match_iou_partners
from spdpose.evaluation.criteria import compute_criteria
from spdpose.evaluation.errors import summarize
from spdpose.evaluation.readers import Frame, make_instances

from ..cli_runner import run_cli
from .conftest import frame_document, label_document, label_instance, object_entry
from .synthetic import axis_rotation, random_frames, srt

CAMERA, MUG, CAN = 3, 6, 4


def _frame(gt: list[tuple], pred: list[tuple]) -> Frame:
    """gt: (class_id, sRT, extents, handle_visibility); pred: (class_id, sRT, extents, score)."""
    def inst(side, rows, last):
        return make_instances(side, [r[0] for r in rows], np.array([r[1] for r in rows]),
                              np.array([r[2] for r in rows]),
                              [r[3] for r in rows] if last == "scores" else None,
                              [r[3] for r in rows] if last == "hv" else None)
    return Frame("0000", inst("gt", gt, "hv"), inst("pred", pred, "scores"))


def test_known_scale_extent_rotation_and_shift_are_recovered():
    extent = np.array([0.6, 0.4, 0.5])
    gt_m = srt(0.2, np.eye(3), [0.0, 0.0, 1.0])
    # Camera: 1.2x scale, 1.1x on every extent, 30 deg about x, 2 cm along x.
    pred_m = srt(0.24, axis_rotation([1, 0, 0], np.radians(30)), [0.02, 0.0, 1.0])
    far = srt(0.2, np.eye(3), [1.0, 0.0, 2.0])  # overlaps nothing: not matched
    frame = _frame([(CAMERA, gt_m, extent, 1)],
                   [(CAMERA, pred_m, 1.1 * extent, 0.9), (CAMERA, far, extent, 0.95)])
    result, pairs = evaluate_with_errors([frame], "fixed")
    assert len(pairs) == 1
    assert pairs.class_id[0] == CAMERA
    assert pairs.scale_ratio[0] == pytest.approx(1.2)
    assert pairs.extent_ratio[0] == pytest.approx(1.1)
    assert pairs.size_ratio[0] == pytest.approx(1.32)
    assert pairs.degrees[0] == pytest.approx(30.0)
    assert pairs.shift_cm[0] == pytest.approx(2.0)
    # The IoU of the pair is the criteria's own, not recomputed.
    crit = compute_criteria([frame], "fixed")
    assert pairs.iou[0] == pytest.approx(float(crit.iou.max()))
    row = summarize(pairs)["camera"]
    assert (row["n_gt"], row["matched"]) == (1, 1)
    # 1.32^3 = 2.30: the volumes are more than 2x apart.
    assert row["volume_off_2x_percent"] == pytest.approx(100.0)
    assert summarize(pairs)["bottle"]["matched"] == 0
    assert summarize(pairs)["bottle"]["degrees"] is None
    assert result.n_gt[CAMERA - 1] == 1


def test_symmetric_pairs_use_the_y_axis_and_small_size_errors_are_not_flagged():
    extent = np.array([0.5, 0.7, 0.5])
    gt_m = srt(0.15, np.eye(3), [0.0, 0.0, 1.0])
    # A can turned 90 deg about its axis is the same can: 0 deg; a 1.1x size is no 2x volume.
    pred_m = srt(0.165, axis_rotation([0, 1, 0], np.radians(90)), [0.0, 0.0, 1.0])
    # A mug with its handle hidden is symmetric too; one with its handle seen is not.
    mug_gt = srt(0.15, np.eye(3), [0.5, 0.0, 1.0])
    mug_pred = srt(0.15, axis_rotation([0, 1, 0], np.radians(40)), [0.5, 0.0, 1.0])
    for hv, expected in ((0, 0.0), (1, 40.0)):
        frame = _frame([(CAN, gt_m, extent, 1), (MUG, mug_gt, extent, hv)],
                       [(CAN, pred_m, extent, 0.8), (MUG, mug_pred, extent, 0.7)])
        _, pairs = evaluate_with_errors([frame], "fixed")
        by_class = dict(zip(pairs.class_id.tolist(), range(len(pairs)), strict=True))
        assert pairs.degrees[by_class[CAN]] == pytest.approx(0.0, abs=1e-4)
        assert pairs.size_ratio[by_class[CAN]] == pytest.approx(1.1)
        assert pairs.degrees[by_class[MUG]] == pytest.approx(expected, abs=1e-4)
        assert summarize(pairs)["can"]["volume_off_2x_percent"] == 0.0


def test_partners_are_the_greedy_matches():
    frames = random_frames(5, 12)
    th = Thresholds()
    crit = compute_criteria(frames, "fixed")
    pred_m, gt_m, partner = match_iou_partners(crit, th)
    old_pred, old_gt = match_iou(crit, th)
    np.testing.assert_array_equal(pred_m, old_pred)
    np.testing.assert_array_equal(gt_m, old_gt)
    gr = crit.groups
    pred_group = np.repeat(np.arange(len(gr)), gr.n_pred)
    gt_group = np.repeat(np.arange(len(gr)), gr.n_gt)
    for t in (0, 10, 50, 75):
        taken = partner[t][pred_m[t]]
        assert np.all(partner[t][~pred_m[t]] == -1)
        # Each matched ground truth is taken by exactly one prediction of its own group.
        assert np.unique(taken).size == taken.size
        np.testing.assert_array_equal(np.sort(taken), np.flatnonzero(gt_m[t]))
        for s in np.flatnonzero(pred_m[t]):
            g = pred_group[s]
            assert gt_group[partner[t, s]] == g
            k, j = s - gr.pred_offset[g], partner[t, s] - gr.gt_offset[g]
            assert crit.matrix("iou", g)[k, j] > th.iou[t]


def test_cli_errors_table_and_json(tmp_path):
    gt_dir, pred_dir = tmp_path / "gt", tmp_path / "pred"
    gt_dir.mkdir()
    pred_dir.mkdir()
    extent = [0.6, 0.4, 0.5]
    gt_m = srt(0.2, np.eye(3), [0.0, 0.0, 1.0])
    pred_m = srt(0.22, np.eye(3), [0.01, 0.0, 1.0])
    (gt_dir / "0000_label.json").write_text(json.dumps(label_document(
        [label_instance("laptop", gt_m, extent)])))
    (pred_dir / "0000.json").write_text(json.dumps(frame_document(
        "0000", [object_entry("laptop", pred_m, extent)])))
    result = run_cli("evaluate", pred_dir, gt_dir, "--errors", "--json", "-")
    assert result.exit_code == 0, result.stderr
    row = json.loads(result.stdout)["errors"]["laptop"]
    assert row["matched"] == 1
    assert row["size_ratio"] == pytest.approx(1.1)
    assert row["scale_ratio"] == pytest.approx(1.1)
    assert row["extent_ratio"] == pytest.approx(1.0)
    assert row["shift_cm"] == pytest.approx(1.0)
    assert "Medians over the pairs matched" in result.stderr
    plain = run_cli("evaluate", pred_dir, gt_dir, "--json", "-", "-q")
    assert "errors" not in json.loads(plain.stdout)
