"""What became of each ground-truth instance in a segmenter's output, in the first of these that
applies (``benchmarks/eval_segmenter.py --outcomes`` counts them per category):

- ``background``: fewer than half of its pixels are foreground (the network sees background);
- ``no core``: fewer than a fifth of its pixels are instance cores (predicted boundary or depth
  discontinuities ate it, so it cannot become an instance of its own);
- then against the found instance (any score) of best mask IoU: ``found`` (IoU >= 0.5, right
  category, score at or above the threshold), ``low score`` (the same below it), ``wrong
  category`` (IoU >= 0.5; the category it was given is returned), ``merged`` (that instance
  covers at least half of it: joined with a neighbour), else ``split`` (into fragments).
"""

from __future__ import annotations

import numpy as np

OUTCOMES = ("found", "low score", "wrong category", "merged", "split", "no core", "background")


def instance_outcome(truth: np.ndarray, category: str, foreground: np.ndarray,
                     cores: np.ndarray, found: list[tuple[str, float, np.ndarray]],
                     threshold: float) -> tuple[str, str | None]:
    """What became of one ground-truth instance (the rules of the module docstring).

    Args:
        truth: (h, w) bool, the instance at the network's resolution.
        category: its category.
        foreground, cores: (h, w) bool maps of the segmenter.
        found: (category, score, (h, w) bool mask) of every instance the segmenter formed.
        threshold: the score threshold of a detection.

    Returns:
        The outcome and, for ``wrong category``, the category given.
    """
    area = np.count_nonzero(truth)
    if np.count_nonzero(foreground & truth) < 0.5 * area:
        return "background", None
    if np.count_nonzero(cores & truth) < 0.2 * area:
        return "no core", None
    best_iou, best = 0.0, None
    for item in found:
        inter = np.count_nonzero(truth & item[2])
        iou = inter / max(np.count_nonzero(truth | item[2]), 1)
        if iou > best_iou:
            best_iou, best = iou, (item, inter)
    if best is not None and best_iou >= 0.5:
        (cat, score, _), _ = best
        if cat != category:
            return "wrong category", cat
        return ("found" if score >= threshold else "low score"), None
    if best is not None and best[1] >= 0.5 * area:
        return "merged", None
    return "split", None
