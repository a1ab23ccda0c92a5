"""Errors object by object: each ground-truth object against its best prediction.

For frames with few objects (real frames with ground truth), mAP is too coarse; these are the
errors a user sees: rotation (the y-axis angle for symmetric categories, as the evaluation),
translation, size and 3D IoU.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spdpose.categories import category_of
from spdpose.evaluation.boxes import iou_3d
from spdpose.evaluation.criteria import (
    MUG_ID,
    SYMMETRIC_IDS,
    rotation_translation_errors,
    similarity_scale,
)
from spdpose.evaluation.readers import Instances


@dataclass(frozen=True)
class ObjectError:
    """One ground-truth object and its matched prediction.

    Attributes:
        gt_index: the object's position in the ground truth.
        category: its category.
        pred_index: the matched prediction's position (None when unmatched).
        matched: whether a prediction of its category overlaps it (3D IoU > 0).
        degrees: rotation error, degrees (None when unmatched).
        shift_cm: translation error, cm.
        size_error: mean over the three axes of |predicted / true metric size - 1|.
        iou: 3D IoU (``fixed`` routine, maximised over y rotations when symmetric).
    """

    gt_index: int
    category: str
    matched: bool
    pred_index: int | None = None
    degrees: float | None = None
    shift_cm: float | None = None
    size_error: float | None = None
    iou: float | None = None


def _symmetric(class_id: int, handle_visibility: int) -> bool:
    return class_id in SYMMETRIC_IDS or (class_id == MUG_ID and handle_visibility == 0)


def object_errors(pred: Instances, gt: Instances) -> list[ObjectError]:
    """Match each ground-truth object to a prediction and measure the errors.

    Pairs of the same category are matched greedily by decreasing 3D IoU, each prediction at
    most once (the evaluation's rule, without score order: every prediction is a candidate).

    Returns:
        One :class:`ObjectError` per ground-truth object, in ground-truth order.
    """
    pairs = []
    for g in range(len(gt)):
        sym = _symmetric(int(gt.class_ids[g]), int(gt.handle_visibility[g]))
        for p in range(len(pred)):
            if pred.class_ids[p] != gt.class_ids[g]:
                continue
            iou = float(iou_3d("fixed", pred.srt[p:p + 1], pred.sizes[p:p + 1], gt.srt[g:g + 1],
                               gt.sizes[g:g + 1], np.array([sym]))[0])
            if iou > 0:
                pairs.append((iou, g, p, sym))
    taken_g: dict[int, tuple[int, float, bool]] = {}
    taken_p: set[int] = set()
    for iou, g, p, sym in sorted(pairs, key=lambda x: -x[0]):
        if g not in taken_g and p not in taken_p:
            taken_g[g] = (p, iou, sym)
            taken_p.add(p)
    out = []
    for g in range(len(gt)):
        category = category_of(int(gt.class_ids[g]))
        if g not in taken_g:
            out.append(ObjectError(g, category, False))
            continue
        p, iou, sym = taken_g[g]
        deg, cm = rotation_translation_errors(pred.srt[p:p + 1], gt.srt[g:g + 1], np.array([sym]))
        size_p = similarity_scale(pred.srt[p:p + 1])[0] * pred.sizes[p]
        size_g = similarity_scale(gt.srt[g:g + 1])[0] * gt.sizes[g]
        out.append(ObjectError(g, category, True, p, float(deg[0]), float(cm[0]),
                               float(np.mean(np.abs(size_p / size_g - 1.0))), iou))
    return out
