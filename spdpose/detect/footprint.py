"""Objects that touch in the image, told apart by their footprints on the table.

Seen from above, the points of an object standing on a table fall inside its footprint: a
bowl's rim and inner wall make a ring, a mug's a ring with its handle, a laptop's keyboard a
rectangle. Two objects side by side, or one behind the other, touch in the image but their
footprints touch at most at a point. On a grid over the table plane the occupied cells, with
the holes of the rings filled, are one blob per object joined by thin necks: each object is a
prominent maximum of the distance to the blob's edge (:func:`footprint_peaks`). Rings left open
(the back of a rim lost) do not fill; their circles are fitted instead (:func:`rim_circles`).
Either way each object is a disc, and each point goes to the disc it lies deepest in
(:func:`nearest_disc`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class FootprintSettings:
    """How footprints are split (lengths in metres).

    Attributes:
        cell_m: grid cell on the table plane.
        close_cells: occupied cells are grown and shrunk by this many cells (closing) before
            the holes are filled, so that a ring with gaps (depth holes) still closes.
        min_core_m: an object's footprint reaches at least this far inside from its edge (it
            is at least twice as wide): handles, lids seen edge-on and thin ledges are no
            object of their own.
        narrowing: two objects' footprints narrow between them: where they join, the depth
            inside the edge is at most this fraction of the smaller one's deepest cell (and
            at least two cells less); a keyboard's or a bowl's footprint does not narrow.
        rim_m, radius_m, min_arc_deg, min_rim_points, circle_iterations, seed: open rings
            (the back of a rim lost to a depth hole or to a ledge the object stands against)
            do not fill; their circles are fitted instead (RANSAC, ``circle_iterations``
            draws from ``seed``): a circle of a radius within ``radius_m`` with at least
            ``min_rim_points`` points within ``rim_m`` of it, covering ``min_arc_deg`` of its
            rim; fitted to at most ``max_fit_points`` evenly spaced points.
    """

    cell_m: float = 0.005
    close_cells: int = 1
    min_core_m: float = 0.025
    narrowing: float = 0.8
    rim_m: float = 0.008
    radius_m: tuple[float, float] = (0.025, 0.14)
    min_arc_deg: float = 150.0
    min_rim_points: int = 40
    circle_iterations: int = 150
    max_fit_points: int = 200
    seed: int = 0


def filled_footprint(xy: np.ndarray, s: FootprintSettings) -> tuple[np.ndarray, np.ndarray]:
    """The occupied grid cells of points on the table plane, closed and with holes filled.

    Args:
        xy: (N, 2) float, m.

    Returns:
        (H, W) uint8 occupancy and the points' (N, 2) int cells (column, row).
    """
    pad = s.close_cells + 2
    ij = np.floor((xy - xy.min(axis=0)) / s.cell_m).astype(int) + pad
    w, h = ij.max(axis=0) + pad + 1
    occupied = np.zeros((h, w), np.uint8)
    occupied[ij[:, 1], ij[:, 0]] = 1
    if s.close_cells > 0:
        kernel = np.ones((2 * s.close_cells + 1,) * 2, np.uint8)
        occupied = cv2.morphologyEx(occupied, cv2.MORPH_CLOSE, kernel)
    # The rings' holes are what the outside, flood-filled from a corner, does not reach.
    outside = occupied.copy()
    cv2.floodFill(outside, np.zeros((h + 2, w + 2), np.uint8), (0, 0), 1)
    return occupied | (1 - outside), ij


def footprint_peaks(depth_in: np.ndarray, s: FootprintSettings) -> list[tuple[int, int, float]]:
    """The footprint's objects: the prominent maxima of its depth inside the edge.

    A sweep from the deepest level down: a piece appearing at a level is a new maximum; where
    pieces join, the lower maxima that the joining level does not narrow enough
    (:class:`FootprintSettings`) are dropped (the highest always stays).

    Args:
        depth_in: (H, W) float, distance of each cell to the footprint's edge, m.

    Returns:
        (row, column, depth m) per maximum, deepest first.
    """
    peaks: list[tuple[int, int, float]] = []
    for level in np.arange(float(depth_in.max()), 0.0, -s.cell_m):
        _, pieces = cv2.connectedComponents((depth_in >= level).astype(np.uint8))
        kept: list[tuple[int, int, float]] = []
        owner: dict[int, list[tuple[int, int, float]]] = {}
        for peak in peaks:
            owner.setdefault(int(pieces[peak[0], peak[1]]), []).append(peak)
        for group in owner.values():
            group.sort(key=lambda p: -p[2])
            kept.append(group[0])
            kept.extend(p for p in group[1:]
                        if level <= min(s.narrowing * p[2], p[2] - 1.5 * s.cell_m))
        for k in set(range(1, int(pieces.max()) + 1)) - set(owner):
            vals = np.where(pieces == k, depth_in, -1.0)
            r, c = np.unravel_index(int(np.argmax(vals)), vals.shape)
            if vals[r, c] >= s.min_core_m:
                kept.append((int(r), int(c), float(vals[r, c])))
        peaks = kept
    return sorted(peaks, key=lambda p: -p[2])


def footprint_parts(xy: np.ndarray, s: FootprintSettings = FootprintSettings()) -> np.ndarray:
    """Which object each point of a group belongs to, from the group's footprint.

    Each maximum is a disc (centre its cell, radius its depth inside the edge), each fitted
    rim too; each point goes to its :func:`nearest_disc`.

    Args:
        xy: (N, 2) float, the points' coordinates on the table plane, m.

    Returns:
        (N,) int labels 0..k-1 (all 0 when the footprint shows one object or none).
    """
    if len(xy) < 3:
        return np.zeros(len(xy), int)
    filled, ij = filled_footprint(xy, s)
    depth_in = cv2.distanceTransform(filled, cv2.DIST_L2, 5) * s.cell_m
    peaks = footprint_peaks(depth_in, s)
    if len(peaks) >= 2:
        centres = np.array([(c, r) for r, c, _ in peaks], float) * s.cell_m
        return nearest_disc(ij * s.cell_m, centres, np.array([d for _, _, d in peaks]))
    # Two objects side by side, each at least 2 min_core_m wide, span twice that.
    if np.ptp(xy, axis=0).max() < 4 * s.min_core_m:
        return np.zeros(len(xy), int)
    circles = rim_circles(xy[:: max(1, len(xy) // s.max_fit_points)], s)
    if len(circles) < 2:
        return np.zeros(len(xy), int)
    return nearest_disc(xy, np.array([c for c, _ in circles]), np.array([r for _, r in circles]))


def nearest_disc(xy: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(N,) index of the disc each point lies deepest in (or nearest to, outside all): the
    smallest distance to a centre minus that disc's radius, so that touching discs of
    different sizes part where they touch.

    Args:
        xy: (N, 2) m; centres: (K, 2) m; radii: (K,) m.
    """
    return np.argmin(np.linalg.norm(xy[:, None, :] - centres[None], axis=2) - radii, axis=1)


def circle_through(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centres (K, 2) and radii (K,) of the circles through three points each ((K, 2) each;
    radius inf for collinear points).
    """
    d = 2 * (a[:, 0] * (b[:, 1] - c[:, 1]) + b[:, 0] * (c[:, 1] - a[:, 1])
             + c[:, 0] * (a[:, 1] - b[:, 1]))
    sa, sb, sc = (a * a).sum(1), (b * b).sum(1), (c * c).sum(1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = (sa * (b[:, 1] - c[:, 1]) + sb * (c[:, 1] - a[:, 1]) + sc * (a[:, 1] - b[:, 1])) / d
        uy = (sa * (c[:, 0] - b[:, 0]) + sb * (a[:, 0] - c[:, 0]) + sc * (b[:, 0] - a[:, 0])) / d
    centres = np.stack([ux, uy], axis=1)
    radii = np.linalg.norm(a - centres, axis=1)
    radii[~np.isfinite(radii)] = np.inf
    return centres, radii


def rim_circles(xy: np.ndarray, s: FootprintSettings) -> list[tuple[np.ndarray, float]]:
    """The rims in a footprint: circles fitted one after the other (RANSAC), each taking its
    points off before the next, while the circle with the most points on it is a rim: it
    covers ``min_arc_deg`` of its rim and is hollow (fewer points well inside it than on it;
    a keyboard's or a box's filled footprint has no rim).

    Returns:
        (centre (2,), radius m) per rim, most points first.
    """
    rng = np.random.default_rng(s.seed)
    left = np.asarray(xy, np.float64)
    out: list[tuple[np.ndarray, float]] = []
    while len(left) >= s.min_rim_points and len(out) < 4:
        picks = rng.integers(0, len(left), size=(s.circle_iterations, 3))
        centres, radii = circle_through(left[picks[:, 0]], left[picks[:, 1]], left[picks[:, 2]])
        ok = np.flatnonzero((radii >= s.radius_m[0]) & (radii <= s.radius_m[1]))
        if len(ok) == 0:
            break
        dist = np.linalg.norm(left[:, None, :] - centres[ok][None], axis=2)
        count = (np.abs(dist - radii[ok]) < s.rim_m).sum(axis=0)
        # The circle with the most points on it must be a rim; when it is not, the footprint
        # shows no more rims (trying weaker circles parts single objects).
        best = int(np.argmax(count))
        d, r = dist[:, best], radii[ok[best]]
        on = np.abs(d - r) < s.rim_m
        offset = left[on] - centres[ok[best]]
        sectors = np.unique(np.floor((np.degrees(np.arctan2(offset[:, 1], offset[:, 0])) + 180.0)
                                     / 10.0).astype(int) % 36)
        if (count[best] < s.min_rim_points or (d < r - 2 * s.rim_m).sum() > count[best] // 2
                or len(sectors) * 10.0 < s.min_arc_deg):
            break
        centre, radius = centres[ok[best]], float(radii[ok[best]])
        out.append((centre, radius))
        left = left[dist[:, best] > radius + s.rim_m]
    return out
