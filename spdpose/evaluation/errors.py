"""By how much predictions miss: per-category errors of the pairs the pose metrics score.

The AP tables say how often a threshold is met, not why it is missed. This breakdown takes the
pairs that enter the reference's pose metrics (greedy 3D IoU matching at ``pose_iou``, 0.1) and
reports their IoU, rotation and translation errors, and the size error split into its two
factors: the similarity's scale (from the fitted correspondences) and the NOCS box extents (from
the reconstruction). Two boxes whose volumes differ by more than 2x cannot reach IoU 0.5 in any
pose (the intersection is at most the smaller volume, the union at least the larger), so the
share of such pairs bounds what 3D50 can reach through size alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.evaluation.ap import Thresholds, match_iou_partners
from spdpose.evaluation.criteria import PairCriteria, concatenate, similarity_scale
from spdpose.evaluation.readers import Frame

#: Volume ratio beyond which a pair's 3D IoU is below 0.5 whatever its pose.
VOLUME_RATIO_CAP = 2.0


@dataclass(frozen=True)
class PairErrors:
    """The matched pairs and their errors (one entry per pair, in group order).

    Attributes:
        class_id: (K,) NOCS class id.
        frame: (K,) index of the pair's frame.
        iou: (K,) 3D IoU in the criteria's mode.
        degrees: (K,) rotation error, degrees (y-axis angle for symmetric pairs).
        shift_cm: (K,) translation error, cm.
        scale_ratio: (K,) predicted / true similarity scale (cube root of the 3x3 determinant).
        extent_ratio: (K,) predicted / true NOCS box extents, cube root of the volume ratio.
        size_ratio: (K,) predicted / true metric size: scale_ratio * extent_ratio.
        n_gt: (6,) ground-truth objects per category (matched or not).
    """

    class_id: np.ndarray
    frame: np.ndarray
    iou: np.ndarray
    degrees: np.ndarray
    shift_cm: np.ndarray
    scale_ratio: np.ndarray
    extent_ratio: np.ndarray
    size_ratio: np.ndarray
    n_gt: np.ndarray

    def __len__(self) -> int:
        return int(self.class_id.shape[0])


def pair_errors(frames: list[Frame], crit: PairCriteria, pose_iou: float = 0.1) -> PairErrors:
    """The errors of the pairs matched at 3D IoU > ``pose_iou``.

    Args:
        frames: the frames ``crit`` was computed from (same order).
        crit: their pair criteria (:func:`~spdpose.evaluation.criteria.compute_criteria`).
        pose_iou: the matching threshold (the reference's pose metrics use 0.1).
    """
    groups = crit.groups
    pred_m, _, partner = match_iou_partners(crit, Thresholds(iou=np.array([pose_iou]),
                                                             pose_iou=pose_iou))
    p_slot = np.flatnonzero(pred_m[0])
    g_slot = partner[0, p_slot]
    owner = np.repeat(np.arange(len(groups)), groups.n_pred)[p_slot]
    k = p_slot - groups.pred_offset[owner]
    j = g_slot - groups.gt_offset[owner]
    pair = groups.pair_offset[owner] + k * groups.n_gt[owner] + j
    pred, gt = concatenate(frames, "pred"), concatenate(frames, "gt")
    pi, gi = groups.pred_index[p_slot], groups.gt_index[g_slot]

    def box_volume(sizes: np.ndarray) -> np.ndarray:
        return np.prod(sizes, axis=1)

    with np.errstate(divide="ignore", invalid="ignore"):
        scale_ratio = similarity_scale(pred["srt"][pi]) / similarity_scale(gt["srt"][gi])
        extent_ratio = np.cbrt(box_volume(pred["sizes"][pi]) / box_volume(gt["sizes"][gi]))
    all_gt_cls = np.repeat(groups.class_id, groups.n_gt)
    n_gt = np.bincount(all_gt_cls - 1, minlength=len(CATEGORIES)).astype(np.int64)
    return PairErrors(
        class_id=groups.class_id[owner], frame=groups.frame[owner],
        iou=crit.iou[pair].astype(np.float64), degrees=crit.degrees[pair],
        shift_cm=crit.shift_cm[pair], scale_ratio=scale_ratio, extent_ratio=extent_ratio,
        size_ratio=scale_ratio * extent_ratio, n_gt=n_gt)


def _median(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return float(np.median(values)) if values.size else None


def summarize(errors: PairErrors) -> dict[str, dict[str, float | int | None]]:
    """Medians per category and over all pairs (``all``).

    Returns:
        ``{row: {"n_gt", "matched", "iou", "degrees", "shift_cm", "size_ratio", "scale_ratio",
        "extent_ratio", "volume_off_2x_percent"}}``: counts, the medians, and the percentage of
        matched pairs whose volumes differ by more than 2x. None where a row has no pair.
    """
    rows: dict[str, dict[str, float | int | None]] = {}
    masks = [(cat, errors.class_id == c + 1, int(errors.n_gt[c]))
             for c, cat in enumerate(CATEGORIES)]
    masks.append(("all", np.ones(len(errors), bool), int(errors.n_gt.sum())))
    for name, sel, n_gt in masks:
        ratio = errors.size_ratio[sel]
        vol = ratio ** 3
        off = np.count_nonzero((vol > VOLUME_RATIO_CAP) | (vol < 1.0 / VOLUME_RATIO_CAP))
        rows[name] = {
            "n_gt": n_gt,
            "matched": int(sel.sum()),
            "iou": _median(errors.iou[sel]),
            "degrees": _median(errors.degrees[sel]),
            "shift_cm": _median(errors.shift_cm[sel]),
            "size_ratio": _median(ratio),
            "scale_ratio": _median(errors.scale_ratio[sel]),
            "extent_ratio": _median(errors.extent_ratio[sel]),
            "volume_off_2x_percent": 100.0 * off / sel.sum() if sel.any() else None,
        }
    return rows
