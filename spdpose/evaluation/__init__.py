"""``spdpose evaluate``: NOCS mAP with the published (legacy), fixed or exact 3D IoU.

Modules: :mod:`~spdpose.evaluation.boxes` (the IoU modes), :mod:`~spdpose.evaluation.criteria`
(per-pair IoU, degrees and cm, computed once), :mod:`~spdpose.evaluation.ap` (matching, AP and
accuracy), :mod:`~spdpose.evaluation.readers` (predictions and ground truth),
:mod:`~spdpose.io.safe_pickle` (the restricted unpickler),
:mod:`~spdpose.evaluation.errors` (by how much the scored pairs miss) and
:mod:`~spdpose.evaluation.report` (table, JSON and plot).
"""

from __future__ import annotations

from spdpose.errors import InputError
from spdpose.evaluation.ap import EvaluationResult, Thresholds, evaluate_criteria
from spdpose.evaluation.boxes import IOU_MODES
from spdpose.evaluation.criteria import PairCriteria, compute_criteria
from spdpose.evaluation.errors import PairErrors, pair_errors
from spdpose.evaluation.readers import Frame, Instances

#: The default IoU mode: the axis bug of the published routine corrected (docs/evaluate.md).
DEFAULT_IOU_MODE = "fixed"


def _criteria(frames: list[Frame], iou_mode: str) -> PairCriteria:
    if iou_mode not in IOU_MODES:
        raise InputError("--iou", f"unknown IoU mode {iou_mode!r} (known: {', '.join(IOU_MODES)})")
    if not frames:
        raise InputError(None, "no frame to evaluate")
    if sum(len(f.gt) for f in frames) == 0:
        raise InputError(None, f"the {len(frames)} frame(s) hold no ground-truth object")
    return compute_criteria(frames, iou_mode)


def evaluate(frames: list[Frame], iou_mode: str = DEFAULT_IOU_MODE,
             thresholds: Thresholds | None = None) -> EvaluationResult:
    """Score predictions against ground truth with the NOCS metrics.

    Args:
        frames: the frames (predictions and ground truth), in the order to rank ties.
        iou_mode: ``legacy`` (published numbers), ``fixed`` (default) or ``exact``.
        thresholds: the threshold grids (default: the reference's).

    Raises:
        InputError: an unknown mode, no frame, or no ground-truth object at all.
    """
    return evaluate_criteria(_criteria(frames, iou_mode), len(frames), thresholds)


def evaluate_with_errors(frames: list[Frame], iou_mode: str = DEFAULT_IOU_MODE,
                         thresholds: Thresholds | None = None
                         ) -> tuple[EvaluationResult, PairErrors]:
    """:func:`evaluate`, and the errors of the pairs its pose metrics score (one criteria pass).

    See :mod:`spdpose.evaluation.errors`; summarise with
    :func:`~spdpose.evaluation.errors.summarize`.
    """
    th = thresholds or Thresholds()
    crit = _criteria(frames, iou_mode)
    return evaluate_criteria(crit, len(frames), th), pair_errors(frames, crit, th.pose_iou)


__all__ = ["DEFAULT_IOU_MODE", "EvaluationResult", "Frame", "IOU_MODES", "Instances",
           "PairErrors", "Thresholds", "evaluate", "evaluate_with_errors"]
