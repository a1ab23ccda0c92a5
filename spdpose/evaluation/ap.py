"""Greedy matching and average precision, as the NOCS evaluation defines them.

- 3D IoU: in each (frame, category) group the predictions, highest score first, each take the
  unmatched ground truth they overlap most; the match counts at threshold t when that IoU is
  strictly above t.
- Pose: only the predictions and ground truth matched at IoU 0.1 take part
  (``use_matches_for_pose``). Each prediction, in the same order, takes the first unmatched ground
  truth, in increasing order of degrees + cm, whose errors are both within the thresholds.
- AP per category over all frames: the predictions sorted by score, precision made
  non-increasing from the right, summed over the recall steps (VOC style). Accuracy: matched
  predictions over all predictions. mAP: the mean over the categories that have ground truth.

Every threshold of a kind is handled at once (the matching is vectorised over thresholds and over
groups of similar size).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.evaluation.criteria import PairCriteria, subset


def _iou_default() -> np.ndarray:
    return np.array([i / 100 for i in range(101)])


def _degree_default() -> np.ndarray:
    return np.array([float(d) for d in range(61)] + [360.0])


def _shift_default() -> np.ndarray:
    return np.array([i / 2 for i in range(21)] + [100.0])


@dataclass(frozen=True)
class Thresholds:
    """The threshold grids (the reference's).

    Attributes:
        iou: (T,) 3D IoU thresholds, 0..1 by 0.01.
        degrees: (D,) rotation thresholds, 0..60 by 1, then 360 (no rotation limit).
        shift_cm: (S,) translation thresholds, 0..10 cm by 0.5, then 100 (no translation limit).
        pose_iou: the IoU match a pair needs to enter the pose metrics.
    """

    iou: np.ndarray = field(default_factory=_iou_default)
    degrees: np.ndarray = field(default_factory=_degree_default)
    shift_cm: np.ndarray = field(default_factory=_shift_default)
    pose_iou: float = 0.1

    def __post_init__(self) -> None:
        if not np.any(np.isclose(self.iou, self.pose_iou)):
            raise ValueError(f"pose_iou {self.pose_iou} must be one of the IoU thresholds")

    def index(self, kind: str, value: float) -> int:
        """Position of ``value`` in the grid ``kind`` (``iou``, ``degrees`` or ``shift_cm``)."""
        grid = getattr(self, kind)
        hits = np.flatnonzero(np.isclose(grid, value))
        if hits.size == 0:
            raise ValueError(f"{value} is not a {kind} threshold")
        return int(hits[0])


def _buckets(order: np.ndarray, size: int = 2048) -> list[np.ndarray]:
    return [order[i:i + size] for i in range(0, order.size, size)]


def _padded(values: np.ndarray, crit: PairCriteria, gids: np.ndarray, pm: int, gm: int,
            fill: float) -> np.ndarray:
    """(b, pm, gm) matrices of a pair criterion for groups ``gids``, padded with ``fill``."""
    gr = crit.groups
    out = np.full((gids.size, pm, gm), fill, dtype=values.dtype)
    p, n = gr.n_pred[gids], gr.n_gt[gids]
    counts = p * n
    row = np.repeat(np.arange(gids.size), counts)
    local = np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    nn = np.repeat(n, counts)
    src = np.repeat(gr.pair_offset[gids], counts) + local
    out[row, local // nn, local % nn] = values[src]
    return out


def _pair_groups(crit: PairCriteria) -> list[np.ndarray]:
    gr = crit.groups
    both = np.flatnonzero((gr.n_pred > 0) & (gr.n_gt > 0))
    order = both[np.lexsort((gr.n_gt[both], gr.n_pred[both]))]
    return _buckets(order)


def match_iou(crit: PairCriteria, thresholds: Thresholds) -> tuple[np.ndarray, np.ndarray]:
    """Greedy 3D IoU matching at every IoU threshold.

    Returns:
        pred_matched (T, Np) and gt_matched (T, Ng) bool, over the group-ordered prediction and
        ground-truth slots of ``crit.groups``.
    """
    pred_matched, gt_matched, _ = _greedy_iou(crit, thresholds, partners=False)
    return pred_matched, gt_matched


def match_iou_partners(crit: PairCriteria, thresholds: Thresholds
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`match_iou`, and which ground truth each matched prediction took.

    Returns:
        pred_matched (T, Np), gt_matched (T, Ng) bool, and partner (T, Np) int64: the
        group-ordered ground-truth slot a prediction was matched to at each threshold, -1 where
        it was not matched.
    """
    pred_matched, gt_matched, partner = _greedy_iou(crit, thresholds, partners=True)
    assert partner is not None
    return pred_matched, gt_matched, partner


def _greedy_iou(crit: PairCriteria, thresholds: Thresholds, partners: bool
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    # The AP path calls this at 101 thresholds: it records partners only when asked.
    gr = crit.groups
    thr = np.asarray(thresholds.iou, np.float64)
    n_t = thr.size
    n_pred_total = int(gr.n_pred.sum())
    n_gt_total = int(gr.n_gt.sum())
    pred_matched = np.zeros((n_t, n_pred_total), bool)
    gt_matched = np.zeros((n_t, n_gt_total), bool)
    partner = np.full((n_t, n_pred_total), -1, np.int64) if partners else None
    for gids in _pair_groups(crit):
        pm, gm = int(gr.n_pred[gids].max()), int(gr.n_gt[gids].max())
        b = gids.size
        iou = _padded(crit.iou, crit, gids, pm, gm, -np.inf).astype(np.float64)
        # Ground truth by decreasing IoU for each prediction (ties: the later one first).
        order = np.argsort(iou, axis=-1, kind="stable")[:, :, ::-1]
        taken = np.arange(gm)[None, None, :] >= gr.n_gt[gids][:, None, None]
        taken = np.broadcast_to(taken, (b, n_t, gm)).copy()
        # rank[b, k, j]: position of ground truth j in prediction k's preference order.
        rank = np.empty_like(order)
        np.put_along_axis(rank, order, np.arange(gm)[None, None, :], axis=-1)
        for k in range(pm):
            active = k < gr.n_pred[gids]
            # The most-preferred ground truth still free, per threshold.
            pref = np.where(taken, gm, rank[:, None, k, :])
            j = pref.argmin(axis=-1)
            free = np.take_along_axis(pref, j[:, :, None], axis=-1)[:, :, 0] < gm
            best = np.take_along_axis(iou[:, k, :], j, axis=-1)
            ok = free & active[:, None] & (best > thr[None, :])
            bi, ti = np.nonzero(ok)
            taken[bi, ti, j[bi, ti]] = True
            pred_matched[ti, gr.pred_offset[gids][bi] + k] = True
            if partner is not None:
                partner[ti, gr.pred_offset[gids][bi] + k] = gr.gt_offset[gids][bi] + j[bi, ti]
        gi_b, ti_b, jj = np.nonzero(taken & (np.arange(gm)[None, None, :]
                                             < gr.n_gt[gids][:, None, None]))
        gt_matched[ti_b, gr.gt_offset[gids][gi_b] + jj] = True
    return pred_matched, gt_matched, partner


def match_pose(crit: PairCriteria, thresholds: Thresholds) -> np.ndarray:
    """Greedy pose matching at every (degree, cm) threshold pair.

    The translation thresholds are handled as the bits of one integer, so the greedy loop runs
    over (groups, degree thresholds) arrays only.

    Args:
        crit: the pair criteria of the predictions and ground truth taking part (with
            ``use_matches_for_pose``: those matched at the pose IoU, see :func:`subset`).
        thresholds: the grids (at most 62 translation thresholds).

    Returns:
        (D, S, Np) bool: the prediction is matched at that threshold pair.
    """
    gr = crit.groups
    deg_t = np.asarray(thresholds.degrees, np.float64)
    cm_t = np.asarray(thresholds.shift_cm, np.float64)
    n_d, n_s = deg_t.size, cm_t.size
    if n_s > 62:
        raise ValueError("at most 62 translation thresholds")
    bits = np.left_shift(np.int64(1), np.arange(n_s, dtype=np.int64))
    matched_bits = np.zeros((int(gr.n_pred.sum()), n_d), np.int64)
    for gids in _pair_groups(crit):
        pm, gm = int(gr.n_pred[gids].max()), int(gr.n_gt[gids].max())
        b = gids.size
        deg = _padded(crit.degrees, crit, gids, pm, gm, np.inf)
        cm = _padded(crit.shift_cm, crit, gids, pm, gm, np.inf)
        # Ground truth by increasing degrees + cm for each prediction.
        order = np.argsort(deg + cm, axis=-1, kind="stable")
        # As the reference: a pair is out only when an error is above its threshold.
        cm_bits = np.where(~(cm[..., None] > cm_t), bits, 0).sum(axis=-1)
        within = np.where(~(deg[..., None] > deg_t), cm_bits[..., None], 0)  # (b, pm, gm, D)
        taken = np.zeros((b, gm, n_d), np.int64)
        rows = np.arange(b)
        for k in range(pm):
            done = np.zeros((b, n_d), np.int64)
            for r in range(gm):
                j = order[:, k, r]
                avail = within[rows, k, j] & ~taken[rows, j] & ~done
                taken[rows, j] |= avail
                done |= avail
            live = np.flatnonzero(k < gr.n_pred[gids])
            matched_bits[gr.pred_offset[gids][live] + k] = done[live]
    matched = (matched_bits[:, :, None] & bits) != 0  # (Np, D, S)
    return np.transpose(matched, (1, 2, 0))


def average_precision(matched: np.ndarray, scores: np.ndarray, n_gt: int
                      ) -> tuple[np.ndarray, np.ndarray]:
    """VOC-style AP and accuracy of ranked detections, for many thresholds at once.

    With detections ranked by score, precision at rank q is tp(q) / q and recall tp(q) / n_gt
    (rounded to float32, as the reference's); both are padded (precision 0 at both ends, recall
    0 and 1), precision is made non-increasing from the right and summed over the recall steps.

    Args:
        matched: (K, N) bool, detection n is a true positive at threshold k.
        scores: (N,) detection scores (ranked highest first, ties: the later one first).
        n_gt: ground-truth objects (recall denominator); must be > 0.

    Returns:
        ap (K,) and accuracy (K,) as fractions (accuracy 0 when there is no detection).
    """
    k, n = matched.shape
    if n == 0:
        return np.zeros(k), np.zeros(k)
    order = np.argsort(scores, kind="stable")[::-1]
    ap = np.zeros(k)
    for start in range(0, k, 64):
        m = matched[start:start + 64, order]
        rows = m.shape[0]
        tp = np.cumsum(m, axis=1)
        zeros = np.zeros((rows, 1))
        precision = np.concatenate([zeros, tp / np.arange(1, n + 1), zeros], axis=1)
        recall = (tp.astype(np.float32) / np.float32(n_gt)).astype(np.float64)
        recall = np.concatenate([zeros, recall, np.ones((rows, 1))], axis=1)
        precision = np.maximum.accumulate(precision[:, ::-1], axis=1)[:, ::-1]
        ap[start:start + 64] = np.sum(np.diff(recall, axis=1) * precision[:, 1:], axis=1)
    return ap, matched.sum(axis=1) / n


@dataclass(frozen=True)
class EvaluationResult:
    """AP and accuracy per category at every threshold (fractions, not percent).

    Attributes:
        iou_mode: the 3D IoU mode.
        n_frames: frames scored.
        thresholds: the grids.
        n_gt: (6,) ground-truth objects per category.
        n_pred: (6,) predictions per category.
        iou_ap, iou_acc: (6, T); NaN for a category without ground truth.
        pose_ap, pose_acc: (6, D, S); NaN for a category without ground truth.
    """

    iou_mode: str
    n_frames: int
    thresholds: Thresholds
    n_gt: np.ndarray
    n_pred: np.ndarray
    iou_ap: np.ndarray
    iou_acc: np.ndarray
    pose_ap: np.ndarray
    pose_acc: np.ndarray

    @property
    def present(self) -> np.ndarray:
        """(6,) bool, the category has ground truth (it counts in the mean)."""
        return self.n_gt > 0

    def mean(self, name: str) -> np.ndarray:
        """The mean over present categories of ``iou_ap``, ``iou_acc``, ``pose_ap`` or ``pose_acc``."""
        values = getattr(self, name)[self.present]
        return values.mean(axis=0)

    def headline(self, name: str = "ap") -> dict[str, dict[str, float | None]]:
        """The seven reported metrics, in percent, per category and as ``mAP``.

        Args:
            name: ``ap`` or ``acc``.

        Returns:
            ``{row: {"3D25": .., "3D50": .., "3D75": .., "5deg2cm": .., "5deg5cm": ..,
            "10deg2cm": .., "10deg5cm": ..}}`` with rows the categories and ``mAP``; None where a
            category has no ground truth.
        """
        th = self.thresholds
        iou = getattr(self, f"iou_{name}")
        pose = getattr(self, f"pose_{name}")
        cols = {f"3D{v}": ("iou", th.index("iou", v / 100)) for v in (25, 50, 75)}
        for d in (5, 10):
            for s in (2, 5):
                cols[f"{d}deg{s}cm"] = ("pose", th.index("degrees", d), th.index("shift_cm", s))

        def row(iou_row: np.ndarray, pose_row: np.ndarray) -> dict[str, float | None]:
            out: dict[str, float | None] = {}
            for col, spec in cols.items():
                v = iou_row[spec[1]] if spec[0] == "iou" else pose_row[spec[1], spec[2]]
                out[col] = None if math.isnan(float(v)) else 100.0 * float(v)
            return out

        table = {cat: row(iou[c], pose[c]) for c, cat in enumerate(CATEGORIES)}
        table["mAP"] = row(self.mean(f"iou_{name}"), self.mean(f"pose_{name}"))
        return table


def evaluate_criteria(crit: PairCriteria, n_frames: int,
                      thresholds: Thresholds | None = None) -> EvaluationResult:
    """Match, then compute AP and accuracy for every category and threshold.

    Args:
        crit: the pair criteria of all frames.
        n_frames: frames scored (for the report).
        thresholds: the grids (default: the reference's).
    """
    th = thresholds or Thresholds()
    gr = crit.groups
    pred_m, gt_m = match_iou(crit, th)
    t_pose = th.index("iou", th.pose_iou)
    pose_crit, _ = subset(crit, pred_m[t_pose], gt_m[t_pose])
    pose_m = match_pose(pose_crit, th)
    pose_gr = pose_crit.groups
    pose_pred_cls = np.repeat(pose_gr.class_id, pose_gr.n_pred)
    pose_gt_cls = np.repeat(pose_gr.class_id, pose_gr.n_gt)
    pred_cls = np.repeat(gr.class_id, gr.n_pred)
    gt_cls = np.repeat(gr.class_id, gr.n_gt)
    n_cat = len(CATEGORIES)
    n_t, n_d, n_s = th.iou.size, th.degrees.size, th.shift_cm.size
    iou_ap = np.full((n_cat, n_t), np.nan)
    iou_acc = np.full((n_cat, n_t), np.nan)
    pose_ap = np.full((n_cat, n_d, n_s), np.nan)
    pose_acc = np.full((n_cat, n_d, n_s), np.nan)
    n_gt = np.zeros(n_cat, np.int64)
    n_pred = np.zeros(n_cat, np.int64)
    for c in range(n_cat):
        p_sel = pred_cls == c + 1
        g_sel = gt_cls == c + 1
        n_gt[c], n_pred[c] = int(g_sel.sum()), int(p_sel.sum())
        if n_gt[c] == 0:
            continue
        scores = gr.pred_scores[p_sel]
        iou_ap[c], iou_acc[c] = average_precision(pred_m[:, p_sel], scores, int(n_gt[c]))
        # Pose: only what was matched at the pose IoU threshold takes part.
        p_pose = pose_pred_cls == c + 1
        n_gt_pose = int((pose_gt_cls == c + 1).sum())
        if n_gt_pose == 0:
            pose_ap[c], pose_acc[c] = 0.0, 0.0
            continue
        flat = pose_m[:, :, p_pose].reshape(n_d * n_s, -1)
        ap, acc = average_precision(flat, pose_gr.pred_scores[p_pose], n_gt_pose)
        pose_ap[c], pose_acc[c] = ap.reshape(n_d, n_s), acc.reshape(n_d, n_s)
    return EvaluationResult(crit.iou_mode, n_frames, th, n_gt, n_pred, iou_ap, iou_acc,
                            pose_ap, pose_acc)
