"""Planes of a depth frame: the support (table) and the walls, by RANSAC."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class ScenePlane:
    """A plane ``normal . p + offset = 0``, normal towards the camera side (offset > 0).

    Attributes:
        normal: (3,) float64, unit, camera frame.
        offset: m (the camera's height over the plane).
        n_inliers: sampled points within the RANSAC distance.
        extent_m: the largest side of the inliers' bounding box, m.
    """

    normal: np.ndarray
    offset: float
    n_inliers: int
    extent_m: float

    @property
    def up(self) -> float:
        """How much the normal points up in the camera frame (camera y points down)."""
        return float(-self.normal[1])

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed distances (N,) of (N, 3) points from the plane, positive on the camera side, m."""
        return np.asarray(points, np.float64) @ self.normal + self.offset


def oriented(normal: np.ndarray, offset: float) -> tuple[np.ndarray, float]:
    """The unit normal and offset of a plane with the camera (origin) on its positive side."""
    normal = np.asarray(normal, np.float64)
    norm = float(np.linalg.norm(normal))
    normal, offset = normal / norm, float(offset) / norm
    if offset < 0:
        normal, offset = -normal, -offset
    return normal, offset


def refit(points: np.ndarray, normal: np.ndarray, offset: float, distance_m: float
          ) -> tuple[np.ndarray, float]:
    """Least-squares plane through the points within ``distance_m`` of a RANSAC plane.

    RANSAC's plane passes through three sampled points; the least-squares one through all
    inliers gives heights over the table that are not biased by the sample's noise.
    """
    near = np.abs(points @ normal + offset) < distance_m
    if near.sum() < 3:
        return normal, offset
    sel = points[near]
    centre = sel.mean(axis=0)
    _, _, vt = np.linalg.svd(sel - centre, full_matrices=False)
    n = vt[2]
    if n @ normal < 0:
        n = -n
    return oriented(n, -float(n @ centre))


def ransac_plane(points: np.ndarray, distance_m: float, iterations: int,
                 rng: np.random.Generator) -> tuple[np.ndarray, float, np.ndarray]:
    """The plane through three of the points that has the most points within ``distance_m``.

    Open3D's ``segment_plane`` does the same but draws its samples on several threads, so
    that its planes, and the detector's objects with them, change from run to run; these
    draws come from ``rng`` alone, and all candidate planes are scored in one product.

    Args:
        points: (N, 3) float64, m (N >= 3).

    Returns:
        The unit normal (3,), the offset (m) and the inliers' indices.
    """
    n = len(points)
    picks = np.sort(rng.integers(0, n, size=(iterations, 3)), axis=1)
    a, b, c = points[picks[:, 0]], points[picks[:, 1]], points[picks[:, 2]]
    normals = np.cross(b - a, c - a)
    norms = np.linalg.norm(normals, axis=1)
    ok = norms > 1e-12
    if not ok.any():
        return np.array([0.0, 0.0, 1.0]), 0.0, np.zeros(0, np.int64)
    normals = normals[ok] / norms[ok, None]
    offsets = -np.einsum("ij,ij->i", normals, a[ok])
    counts = np.zeros(len(normals), np.int64)
    # Scored in float32 (half the memory traffic): the rounding moves a point across the
    # inlier distance only within micrometres of it.
    pts32, normals32, offsets32 = (points.astype(np.float32), normals.T.astype(np.float32),
                                   offsets.astype(np.float32))
    for start in range(0, n, 4096):  # bounded memory: (iterations, 4096) distances at a time
        dist = pts32[start:start + 4096] @ normals32
        dist += offsets32
        counts += (np.abs(dist, out=dist) < distance_m).sum(axis=0)
    best = int(np.argmax(counts))
    inliers = np.flatnonzero(np.abs(points @ normals[best] + offsets[best]) < distance_m)
    return normals[best], float(offsets[best]), inliers


def box_side(points: np.ndarray) -> float:
    """The largest side of the points' robust box (2nd-98th percentile per axis), m.

    Args:
        points: (N, 3) float, m.
    """
    return float(np.max(np.percentile(points, 98, axis=0) - np.percentile(points, 2, axis=0)))


def find_planes(points: np.ndarray, *, max_planes: int = 5, distance_m: float = 0.012,
                min_fraction: float = 0.04, iterations: int = 400, seed: int = 0
                ) -> list[ScenePlane]:
    """Large planes of a point cloud, largest first (RANSAC, :func:`ransac_plane`, repeated on
    what the planes found so far leave).

    Args:
        points: (N, 3) float, metres, camera frame (a sample of the frame's depth points).
        max_planes: most planes taken.
        distance_m: RANSAC inlier distance, m.
        min_fraction: a plane needs at least this fraction of ``points`` as inliers.
        seed: RANSAC's seed: the same points and seed give the same planes.

    Returns:
        The planes, each refitted by least squares to its inliers.
    """
    pts = np.asarray(points, np.float64)
    if len(pts) < 3:
        return []
    rng = np.random.default_rng(seed)
    keep = np.arange(len(pts))
    planes: list[ScenePlane] = []
    min_inliers = max(3, int(min_fraction * len(pts)))
    for _ in range(max_planes):
        if len(keep) < min_inliers:
            break
        model_normal, model_offset, inliers = ransac_plane(pts[keep], distance_m, iterations, rng)
        if len(inliers) < min_inliers:
            break
        normal, offset = oriented(model_normal, model_offset)
        normal, offset = refit(pts[keep], normal, offset, distance_m)
        planes.append(ScenePlane(normal, offset, len(inliers), box_side(pts[keep[inliers]])))
        keep = np.delete(keep, inliers)
    return planes


def standing_extent(plane: ScenePlane, grid: np.ndarray, valid: np.ndarray,
                    support: ScenePlane, *, distance_m: float = 0.012,
                    above_m: float = 0.03) -> float:
    """How far a plane stands over the table as one piece: the :func:`box_side` of the largest
    8-connected region of grid points within ``distance_m`` of
    the plane and more than ``above_m`` over the support.

    A laptop's lid meets the table along its hinge, and its plane's inliers run on along that
    line through the table and through whatever else happens to be coplanar; measured over all
    of them a 30 cm lid can reach a wall's 0.8 m. A wall stands over the table as one wide
    piece.

    Args:
        plane, support: the candidate wall and the table.
        grid: (h, w, 3) float, points of a regular sub-sampling of the frame's pixels, m.
        valid: (h, w) bool, where ``grid`` has depth.

    Returns:
        m; 0 when no point stands over the table.
    """
    near = valid & (np.abs(plane.height(grid)) < distance_m) & (support.height(grid) > above_m)
    if near.sum() < 3:
        return 0.0
    _, labels, stats, _ = cv2.connectedComponentsWithStats(near.astype(np.uint8), connectivity=8)
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    sel = np.asarray(grid, np.float64)[labels == biggest]
    return box_side(sel) if len(sel) >= 3 else 0.0


def support_and_walls(planes: list[ScenePlane], *, min_up: float = 0.3,
                      wall_extent_m: float = 0.8, same_deg: float = 20.0,
                      extent: Callable[[ScenePlane, ScenePlane], float] | None = None
                      ) -> tuple[ScenePlane | None, list[ScenePlane]]:
    """The support plane (the largest plane facing up) and the walls (the other large planes
    that do not face up: :attr:`ScenePlane.up` below ``min_up`` and an extent of at least
    ``wall_extent_m``; smaller ones can be objects' faces, a laptop's screen).

    Args:
        extent: the extent of a candidate wall given the support (e.g.
            :func:`standing_extent`), where its inliers' :attr:`ScenePlane.extent_m` is not
            enough; asked only of planes whose ``extent_m`` is large enough.
    """
    up = [p for p in planes if p.up >= min_up]
    support = max(up, key=lambda p: p.n_inliers) if up else None
    walls: list[ScenePlane] = []
    for p in planes:
        if p.up >= min_up or p.extent_m < wall_extent_m:
            continue
        if extent is not None and support is not None and extent(p, support) < wall_extent_m:
            continue
        # RANSAC takes a noisy wall in two slices at a small angle; the second slice, extended,
        # would cut into the objects standing in front of the wall.
        if any(float(p.normal @ w.normal) > np.cos(np.radians(same_deg)) for w in walls):
            continue
        walls.append(p)
    return support, walls
