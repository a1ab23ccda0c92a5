"""Instance masks of a real frame from its ground-truth boxes and its depth.

A REAL275 label pickle has poses and sizes but no masks (the NOCS mask files are not always at
hand). A pixel belongs to an instance when its back-projected point lies inside the instance's
box, enlarged by a margin for depth noise, and clearly above the box's bottom face (the table the
object stands on lies at that face). Where enlarged boxes overlap, the box whose centre is
nearest in units of its own half-extents wins.
"""

from __future__ import annotations

import numpy as np

from spdpose.evaluation.criteria import similarity_scale
from spdpose.geometry.camera import Intrinsics, backproject


def masks_from_boxes(depth_m: np.ndarray, intrinsics: Intrinsics, srt: np.ndarray,
                     sizes: np.ndarray, *, margin_m: float = 0.01,
                     above_bottom_m: float = 0.008) -> np.ndarray:
    """An instance-id image from posed boxes.

    Args:
        depth_m: (H, W) float, metres (0 = no depth).
        srt: (N, 4, 4) NOCS -> camera similarities (scale inside the rotation block), metres.
        sizes: (N, 3) box sizes in NOCS units (the metric size is scale * size).
        margin_m: how far outside a box's sides and top a point may lie, m.
        above_bottom_m: how far above the bottom face (-y) a point must lie, m.

    Returns:
        (H, W) uint8: 0 for no instance, i + 1 for the i-th box.
    """
    h, w = depth_m.shape
    rows, cols = np.nonzero(depth_m > 0)
    points = backproject(depth_m, intrinsics, rows, cols).astype(np.float64)
    best = np.full(points.shape[0], np.inf)
    label = np.zeros(points.shape[0], np.uint8)
    srt = np.asarray(srt, np.float64)
    for i, (m, scale, size) in enumerate(zip(srt, similarity_scale(srt),
                                             np.asarray(sizes, np.float64), strict=True)):
        rotation = m[:3, :3] / scale
        half = 0.5 * scale * size
        local = (points - m[:3, 3]) @ rotation  # rotation^T (p - t), metres in the box's frame
        inside = np.all(np.abs(local) <= half + margin_m, axis=1)
        inside &= local[:, 1] >= -half[1] + above_bottom_m
        reach = np.max(np.abs(local) / half, axis=1)
        take = inside & (reach < best)
        best[take] = reach[take]
        label[take] = i + 1
    out = np.zeros((h, w), np.uint8)
    out[rows, cols] = label
    return out
