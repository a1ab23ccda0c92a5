"""Checks of poses against the table they stand on, for real frames without ground truth.

Upright objects on a table have their y (up) axis along the table's normal, and their height is
what the depth shows above the table. Both are measured from the depth alone, so a frame with
instance masks but no poses can still judge a pipeline's tilt and height.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spdpose.detect.planes import find_planes
from spdpose.geometry.camera import Intrinsics, backproject


@dataclass(frozen=True)
class Plane:
    """A plane ``normal . p + offset = 0`` with a unit normal pointing up (towards the camera's
    -y, the way up in a camera looking at a table).

    Attributes:
        normal: (3,) float64, unit.
        offset: m.
        n_inliers: depth points within the RANSAC distance of it.
    """

    normal: np.ndarray
    offset: float
    n_inliers: int

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed distances (N,) of (N, 3) points above the plane, m."""
        return np.asarray(points, np.float64) @ self.normal + self.offset


def support_plane(depth_m: np.ndarray, intrinsics: Intrinsics, *, max_planes: int = 4,
                  distance_m: float = 0.01, min_up: float = 0.7, seed: int = 0,
                  stride: int = 2) -> Plane | None:
    """The largest roughly horizontal plane of a depth map (the table), by RANSAC.

    Planes are taken off the point cloud largest first (the geometric detector's seeded RANSAC,
    :func:`spdpose.detect.planes.find_planes`, so that the same frame gives the same plane on
    every run); the first one whose normal is within ``acos(min_up)`` of the camera's vertical
    is the support.

    Args:
        depth_m: (H, W) float, metres (0 = no depth).
        max_planes: how many planes to try.
        distance_m: RANSAC inlier distance, m.
        min_up: smallest |normal . (0, -1, 0)| of a support plane.
        seed: RANSAC's seed.
        stride: RANSAC sees every n-th pixel in both directions.

    Returns:
        The plane, or None when no plane of ``max_planes`` is horizontal enough.
    """
    rows, cols = np.nonzero(depth_m[::stride, ::stride] > 0)
    if rows.size < 3:
        return None
    points = backproject(depth_m, intrinsics, rows * stride, cols * stride).astype(np.float64)
    for plane in find_planes(points, max_planes=max_planes, distance_m=distance_m,
                             min_fraction=0.01, iterations=1000, seed=seed):
        normal, d = plane.normal, plane.offset
        if abs(normal[1]) >= min_up:
            if normal[1] > 0:  # camera y points down: the up normal has y < 0
                normal, d = -normal, -d
            return Plane(normal, float(d), plane.n_inliers)
    return None


def tilt_degrees(rotation: np.ndarray, plane: Plane) -> float:
    """Angle between an object's y axis and the plane's normal, degrees in [0, 90] (an
    object lying upside down counts as upright: the sign of y is the network's business).
    """
    y = np.asarray(rotation, np.float64)[:, 1]
    cos = abs(float(y @ plane.normal)) / float(np.linalg.norm(y))
    return float(np.degrees(np.arccos(min(cos, 1.0))))


def height_above(mask: np.ndarray, depth_m: np.ndarray, intrinsics: Intrinsics, plane: Plane,
                 quantile: float = 0.98) -> float | None:
    """An object's height over the table from its depth: a high quantile of its points'
    heights (robust to a few flying pixels), m; None without depth in the mask.
    """
    rows, cols = np.nonzero(mask & (depth_m > 0))
    if rows.size == 0:
        return None
    return float(np.quantile(plane.height(backproject(depth_m, intrinsics, rows, cols)),
                             quantile))


def box_height(rotation: np.ndarray, size_m: np.ndarray, plane: Plane) -> float:
    """Height over its lowest corner of a posed box, measured along the plane's normal, m.

    Args:
        rotation: (3, 3) the box's rotation.
        size_m: (3,) its metric size.
    """
    axes = np.asarray(rotation, np.float64) * np.asarray(size_m, np.float64)[None, :]
    return float(np.sum(np.abs(plane.normal @ axes)))
