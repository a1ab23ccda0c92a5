"""What stands on the support plane: candidate pixels, their Euclidean clusters, and the
joining of pieces of one object.

All points are in the camera frame (OpenCV: x right, y down, z forward), metres.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np
import open3d as o3d

from spdpose.detect.planes import ScenePlane
from spdpose.detect.rgbd import depth_edges
from spdpose.geometry.camera import Intrinsics


def pixel_points(depth_m: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Back-projection of every pixel.

    Args:
        depth_m: (H, W) float, metres (0 = missing).

    Returns:
        (H, W, 3) float32 points, metres (0 where the depth is missing).
    """
    h, w = depth_m.shape
    z = depth_m.astype(np.float32)
    u = (np.arange(w, dtype=np.float32) - np.float32(intrinsics.cx)) / np.float32(intrinsics.fx)
    v = (np.arange(h, dtype=np.float32) - np.float32(intrinsics.cy)) / np.float32(intrinsics.fy)
    return np.stack([z * u[None, :], z * v[:, None], z], axis=-1)


def plane_basis(normal: np.ndarray) -> np.ndarray:
    """(2, 3) orthonormal in-plane axes of a plane with the unit ``normal`` (3,)."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    a = np.cross(normal, ref)
    a /= np.linalg.norm(a)
    return np.stack([a, np.cross(normal, a)])


def inside_hull(hull_xy: np.ndarray, query_xy: np.ndarray, *, margin_m: float,
                cell_m: float = 0.01) -> np.ndarray:
    """Whether points lie inside the convex hull of other points grown by ``margin_m``, in
    plane coordinates.

    Args:
        hull_xy: (N, 2) float, m (N >= 3).
        query_xy: (M, 2) float, m.

    Returns:
        (M,) bool.
    """
    hull = cv2.convexHull(hull_xy.astype(np.float32)).reshape(-1, 2)
    lo = hull.min(axis=0) - margin_m - 2 * cell_m
    size = np.ceil((hull.max(axis=0) + margin_m + 2 * cell_m - lo) / cell_m).astype(int) + 1
    grid = np.zeros((size[1], size[0]), np.uint8)
    cv2.fillConvexPoly(grid, np.round((hull - lo) / cell_m).astype(np.int32), 1)
    r = int(round(margin_m / cell_m))
    if r > 0:
        grid = cv2.dilate(grid, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2))
    ij = np.round((query_xy - lo) / cell_m).astype(int)
    ok = (ij[:, 0] >= 0) & (ij[:, 1] >= 0) & (ij[:, 0] < size[0]) & (ij[:, 1] < size[1])
    out = np.zeros(len(query_xy), bool)
    out[ok] = grid[ij[ok, 1], ij[ok, 0]] > 0
    return out


@dataclass
class SceneGeometry:
    """A frame's points against its support plane.

    Attributes:
        support: the table; walls: the large planes that do not face up.
        points: (H, W, 3) float32, metres; valid: (H, W) bool (depth present and in range).
        heights: (H, W) float32 heights over the support, m (0 where not valid).
        candidate: (H, W) bool, the pixels that may belong to an object standing on it.
        intrinsics: the camera at this resolution.
    """

    support: ScenePlane
    walls: list[ScenePlane]
    points: np.ndarray
    valid: np.ndarray
    heights: np.ndarray
    candidate: np.ndarray
    intrinsics: Intrinsics


def candidate_pixels(points: np.ndarray, valid: np.ndarray, support: ScenePlane,
                     walls: list[ScenePlane], *, min_height_m: float, max_height_m: float,
                     table_m: float, wall_band_m: float, footprint_margin_m: float
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Heights over the support and the pixels that may be objects on it: between
    ``min_height_m`` and ``max_height_m`` over it (the printed markers lying on the table stay
    below), not within ``wall_band_m`` of a wall nor behind a wall that backs the table, and
    over the table (its points' convex hull on the plane, grown by ``footprint_margin_m``: a
    laptop's screen leans back over its holes).

    Args:
        points: (H, W, 3) float32, m; valid: (H, W) bool.
        table_m: points this close to the support are the table.

    Returns:
        heights (H, W) float32, m (0 off ``valid``); candidate (H, W) bool.
    """
    flat = points[valid]
    h = flat @ support.normal.astype(np.float32) + np.float32(support.offset)
    heights = np.zeros(valid.shape, np.float32)
    heights[valid] = h
    table = np.abs(h) < table_m
    sel = np.flatnonzero((h >= min_height_m) & (h <= max_height_m))
    cand = np.zeros(len(flat), bool)
    if table.sum() >= 3:
        keep = np.ones(len(sel), bool)
        for wall in walls:
            dist = wall.height(flat[sel])
            keep &= np.abs(dist) > wall_band_m
            # Behind a wall that backs the table (the table on its camera side) nothing stands
            # on it; a cabinet's front below the table's edge has the table behind it instead.
            if np.median(wall.height(flat[table][::7])) > 0:
                keep &= dist > 0
        sel = sel[keep]
        basis = plane_basis(support.normal).astype(np.float32)
        cand[sel] = inside_hull(flat[table][::7] @ basis.T, flat[sel] @ basis.T,
                                margin_m=footprint_margin_m)
    candidate = np.zeros(valid.shape, bool)
    candidate[valid] = cand
    return heights, candidate


def clusters(points: np.ndarray, pixels: np.ndarray, *, eps_m: float, stride: int = 2,
             min_points: int = 4) -> np.ndarray:
    """Euclidean clusters of some pixels' points (Open3D ``cluster_dbscan`` on every
    ``stride``-th pixel in both directions, the labels spread to the pixels between).

    Args:
        points: (H, W, 3) float32, m; pixels: (H, W) bool, the pixels to cluster.
        eps_m: DBSCAN's neighbourhood radius, m.

    Returns:
        (H, W) int32 labels, 0 for none, 1.. per cluster.
    """
    sampled = np.zeros_like(pixels)
    sampled[::stride, ::stride] = pixels[::stride, ::stride]
    ys, xs = np.nonzero(sampled)
    if len(ys) == 0:
        return np.zeros(pixels.shape, np.int32)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
        points[ys, xs].astype(np.float64)))
    lab = np.asarray(cloud.cluster_dbscan(eps_m, min_points))
    small = np.zeros(pixels.shape, np.float32)
    small[ys, xs] = lab + 1
    spread = cv2.dilate(small, np.ones((stride + 1, stride + 1), np.uint8)).astype(np.int32)
    return np.where(pixels, spread, 0)


def grid_clusters(depth_m: np.ndarray, pixels: np.ndarray, *, relative: float,
                  absolute_m: float, grow: int = 0) -> np.ndarray:
    """Connected components of some pixels, cut where the depth jumps between neighbours
    (:func:`spdpose.detect.rgbd.depth_edges`); the edge pixels go back to the component beside
    them (``grow`` dilation steps). A fast stand-in for Euclidean clustering on the image grid.

    Args:
        depth_m: (H, W) float, metres; pixels: (H, W) bool.

    Returns:
        (H, W) int32 labels, 0 for none.
    """
    cores = (pixels & ~depth_edges(np.where(pixels, depth_m, 0), relative, absolute_m))
    _, lab = cv2.connectedComponents(cores.astype(np.uint8), connectivity=8)
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(grow):
        missing = pixels & (lab == 0)
        if not missing.any():
            break
        lab = np.where(missing, cv2.dilate(lab.astype(np.float32), kernel).astype(np.int32), lab)
    return lab.astype(np.int32)


def percentiles(values: np.ndarray, qs: tuple[float, ...]) -> np.ndarray:
    """``np.percentile(values, qs, axis=0)`` (its linear method, to the bit) from one
    partition: the detector takes thousands of percentiles of small arrays per frame, where
    ``np.percentile``'s own overhead is most of the cost.

    Args:
        values: (N, ...) float, N >= 1.

    Returns:
        (len(qs), ...) float64 where ``values`` is float64, else like numpy's.
    """
    v = np.asarray(values)
    n = v.shape[0]
    virtual = np.asarray(qs, np.float64) / 100 * (n - 1)
    prev = np.floor(virtual).astype(np.intp)
    nxt = np.minimum(prev + 1, n - 1)
    part = np.partition(v, np.unique(np.concatenate(([0, n - 1], prev, nxt))), axis=0)
    a, b = part[prev], part[nxt]
    t = (virtual - prev).reshape((-1,) + (1,) * (v.ndim - 1))
    d = b - a
    # numpy's lerp: from the nearer end, so that t = 1 gives b exactly.
    return np.where(t >= 0.5, b - d * (1 - t), a + d * t)


def diameter(xy: np.ndarray) -> float:
    """Robust diameter of (N, 2) points, m: the spread (2nd-98th percentile) along their
    principal axis, so that a few flying pixels at a depth edge do not count.
    """
    if len(xy) < 3:
        return 0.0
    c = xy - xy.mean(axis=0)
    _, vecs = np.linalg.eigh(c.T @ c)
    proj = c @ vecs[:, -1]
    lo, hi = percentiles(proj, (2, 98))
    return float(hi - lo)


#: A segment's base is at most the height that this many of its points lie below: a steep view of a
#: tall object shows a sliver of its lower part, under 2 % of its pixels, that still reaches
#: the table (a bottle seen from 60 degrees up).
BASE_POINTS = 20


@dataclass
class Segment:
    """A group of candidate pixels: an object or a piece of one.

    Attributes:
        pixels: (N,) int64 flat indices into the (H, W) frame; shape: (H, W).
        points: (N, 3) float64, m; heights: (N,) over the support, m; xy: (N, 2) in-plane
            coordinates, m (the footprint on the table).
        box: (y1, x1, y2, x2) pixel bounds, inclusive; diam: the footprint's robust diameter,
            m; top, base: the heights of its top and bottom (98th and 2nd percentiles: robust
            to flying pixels; the base is the :data:`BASE_POINTS`-th lowest point's height
            where that is lower), m.
        holes: flat indices of pixels without depth that belong to it too (a keyboard's).
        step_m: the height over the table of the scenery it stands on (a shelf, the table's
            back ledge), m; 0 on the table.
    """

    pixels: np.ndarray
    shape: tuple[int, int]
    points: np.ndarray
    heights: np.ndarray
    xy: np.ndarray
    box: tuple[int, int, int, int] = field(init=False)
    diam: float = field(init=False)
    top: float = field(init=False)
    base: float = field(init=False)
    holes: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    step_m: float = 0.0

    def __post_init__(self) -> None:
        ys, xs = np.divmod(self.pixels, self.shape[1])
        self.box = (int(ys.min()), int(xs.min()), int(ys.max()), int(xs.max()))
        self.diam = diameter(self.xy)
        self.base, self.top = (float(v) for v in percentiles(self.heights, (2, 98)))
        if len(self.heights) > BASE_POINTS:
            self.base = min(self.base,
                            float(np.partition(self.heights, BASE_POINTS)[BASE_POINTS]))

    @property
    def mask(self) -> np.ndarray:
        """(H, W) bool."""
        out = np.zeros(self.shape, bool)
        out.flat[self.pixels] = True
        out.flat[self.holes] = True
        return out

    @cached_property
    def centre(self) -> np.ndarray:
        """(2,) mean of the footprint, m."""
        return self.xy.mean(axis=0)

    @cached_property
    def sparse(self) -> np.ndarray:
        """(M, 3) every n-th point, M <= about 800 (for distances between segments), m."""
        return self.points[:: max(1, len(self.points) // 800)]

    @cached_property
    def sparse_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(3,) lower and upper corners of :attr:`sparse`'s bounding box, m."""
        return self.sparse.min(axis=0), self.sparse.max(axis=0)

    @cached_property
    def sparse_xy(self) -> np.ndarray:
        """(M, 2) every n-th footprint point, M <= about 400, m."""
        return self.xy[:: max(1, len(self.xy) // 400)]

    @cached_property
    def extents(self) -> np.ndarray:
        """(3,) spreads (2nd-98th percentile) of the points along their principal axes,
        largest first, m.
        """
        c = self.points - self.points.mean(axis=0)
        _, vecs = np.linalg.eigh(c.T @ c)
        proj = c @ vecs[:, ::-1]
        lo, hi = percentiles(proj, (2, 98))
        return hi - lo

    @cached_property
    def tilt_cos(self) -> float:
        """|cos| of the angle between the segment's thinnest principal axis and the table's
        normal: near 1 for a piece lying flat (a keyboard, a book), near 0 for one standing
        (a board, a laptop's lid).
        """
        # xy and heights are the points in a frame of the table (a rigid motion of the camera
        # frame), so the height component of an axis there is its cosine with the normal.
        local = np.column_stack([self.xy, self.heights])
        c = local - local.mean(axis=0)
        _, vecs = np.linalg.eigh(c.T @ c)
        return float(abs(vecs[2, 0]))


def segments_of(labels: np.ndarray, points: np.ndarray, heights: np.ndarray,
                support: ScenePlane, min_pixels: int) -> list[Segment]:
    """One :class:`Segment` per label (0 = none) with at least ``min_pixels`` pixels.

    Args:
        labels: (H, W) int; points: (H, W, 3) m; heights: (H, W) m.
    """
    flat = labels.ravel()
    idx = np.flatnonzero(flat)
    if len(idx) == 0:
        return []
    basis = plane_basis(support.normal)
    order = idx[np.argsort(flat[idx], kind="stable")]
    ids, starts, counts = np.unique(flat[order], return_index=True, return_counts=True)
    pts, hts = points.reshape(-1, 3), heights.ravel()
    out = []
    for start, count in zip(starts, counts, strict=True):
        if count < min_pixels:
            continue
        pix = order[start:start + count]
        p = pts[pix].astype(np.float64)
        out.append(Segment(pix, labels.shape, p, hts[pix].astype(np.float64), p @ basis.T))
    return out


def join(a: Segment, b: Segment) -> Segment:
    """The two segments as one."""
    return Segment(np.concatenate([a.pixels, b.pixels]), a.shape,
                   np.concatenate([a.points, b.points]), np.concatenate([a.heights, b.heights]),
                   np.concatenate([a.xy, b.xy]), holes=np.concatenate([a.holes, b.holes]))


def subset(seg: Segment, keep: np.ndarray) -> Segment:
    """The segment's points where ``keep`` (N,) bool is set."""
    return Segment(seg.pixels[keep], seg.shape, seg.points[keep], seg.heights[keep],
                   seg.xy[keep])


def gap(a: Segment, b: Segment) -> float:
    """Smallest 3D distance between the two segments' :attr:`Segment.sparse` points, m."""
    ca = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(a.sparse))
    cb = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(b.sparse))
    return float(np.min(np.asarray(ca.compute_point_cloud_distance(cb))))


def bounds_apart(alo: np.ndarray, ahi: np.ndarray, blo: np.ndarray, bhi: np.ndarray
                 ) -> np.ndarray:
    """How far two axis-aligned boxes lie apart along each axis (0 where they overlap), m.

    Args:
        alo, ahi, blo, bhi: (..., 3) lower and upper corners, m.

    Returns:
        (..., 3).
    """
    return np.maximum(0.0, np.maximum(alo - bhi, blo - ahi))


def gap_above(a: Segment, b: Segment, distance_m: float) -> bool:
    """Whether :func:`gap` exceeds ``distance_m``; decided from the bounding boxes of the
    sparse points where they are that far apart (most pairs), which costs no distance query.
    """
    (alo, ahi), (blo, bhi) = a.sparse_bounds, b.sparse_bounds
    if float(np.linalg.norm(bounds_apart(alo, ahi, blo, bhi))) > distance_m:
        return True
    return gap(a, b) >= distance_m


def near_pairs(boxes: np.ndarray, radius_px: int) -> np.ndarray:
    """The pairs of pixel bounds that come within ``radius_px`` of each other.

    Args:
        boxes: (N, 4) int (y1, x1, y2, x2), inclusive.

    Returns:
        (M, 2) int indices (i < j), in lexicographic order.
    """
    y1, x1, y2, x2 = (boxes[:, k] for k in range(4))
    far = ((y1[:, None] - radius_px > y2[None, :]) | (y1[None, :] - radius_px > y2[:, None])
           | (x1[:, None] - radius_px > x2[None, :]) | (x1[None, :] - radius_px > x2[:, None]))
    return np.argwhere(np.triu(~far, 1))


def flat(seg: Segment, ratio: float = 0.15) -> bool:
    """Whether the segment's points lie on a plane: its thinnest extent is below ``ratio``
    times its middle one.
    """
    e = seg.extents
    return bool(e[2] < ratio * e[1])


def standing_flat(seg: Segment, ratio: float, lying_cos: float) -> bool:
    """Whether the segment is a flat piece standing up (a board, a laptop's lid): :func:`flat`
    with ``ratio``, its thinnest axis no nearer to the table's normal than ``lying_cos`` (a
    |cos|: a piece lying on the table is no board).
    """
    return flat(seg, ratio) and seg.tilt_cos < lying_cos


#: Two pieces of one object (:func:`same_object`) lie at most this far apart, m: its largest
#: gap, a laptop's keyboard's.
KEYBOARD_GAP_M = 0.06


def same_object(a: Segment, b: Segment, *, gap_m: float = 0.04, growth_m: float = 0.015,
                keyboard_gap_m: float = KEYBOARD_GAP_M) -> bool:
    """Whether two segments are pieces of one object.

    - A container's inside and outside, cut apart at the rim's depth edge: they lie within
      ``gap_m`` of each other, their footprints on the table overlap (centres closer than 0.9
      of the wider one's diameter: the inside seen over the rim lies behind the outside seen
      below it), and together they are hardly wider (``growth_m``) than the
      wider piece; two objects side by side or one behind the other make a wider footprint.
      Flat pieces (a laptop's lid, a board) are no container's.
    - A laptop's keyboard (low, wide, broken off by depth holes) and its lid (a tall flat
      piece): within ``keyboard_gap_m``.
    """
    for low, tall in ((a, b), (b, a)):
        if low.top < 0.05 and low.diam >= 0.12 and tall.top >= 0.1:
            e = tall.extents
            if e[0] >= 0.2 and flat(tall) and not gap_above(low, tall, keyboard_gap_m):
                return True
    wider = max(a.diam, b.diam)
    if np.linalg.norm(a.centre - b.centre) > 0.9 * wider:
        return False
    if flat(a) or flat(b):
        return False
    if diameter(np.concatenate([a.sparse_xy, b.sparse_xy])) > wider + growth_m:
        return False
    return not gap_above(a, b, gap_m)


def merge_segments(segs: list[Segment], *, radius_px: int = 40) -> list[Segment]:
    """Segments joined, largest first, while two of them are pieces of one object
    (:func:`same_object`; only pairs within ``radius_px`` in the image are tried).
    """
    order = sorted(range(len(segs)), key=lambda k: -len(segs[k].points))
    # Each segment carries a key of its own: pairs found apart are remembered by key (a
    # segment never changes; a join is a new segment with a new key).
    live = [(k, segs[k]) for k in order]
    next_key = len(segs)
    apart: set[tuple[int, int]] = set()
    merged = True
    while merged:
        merged = False
        boxes = np.array([seg.box for _, seg in live], np.int64).reshape(-1, 4)
        pairs = near_pairs(boxes, radius_px)
        # Pairs whose points' bounding boxes lie farther apart than any gap within an object
        # are no pieces of one (same_object would say so after its own tests): most pairs.
        lo = np.array([seg.sparse_bounds[0] for _, seg in live]).reshape(-1, 3)
        hi = np.array([seg.sparse_bounds[1] for _, seg in live]).reshape(-1, 3)
        a_, b_ = pairs[:, 0], pairs[:, 1]
        apart_m = np.linalg.norm(bounds_apart(lo[a_], hi[a_], lo[b_], hi[b_]), axis=1)
        for i, j in pairs[apart_m <= KEYBOARD_GAP_M]:
            (ka, a), (kb, b) = live[i], live[j]
            if (ka, kb) in apart:
                continue
            if not same_object(a, b):
                apart.add((ka, kb))
                continue
            live[i] = (next_key, join(a, b))
            next_key += 1
            del live[j]
            merged = True
            break
    return [seg for _, seg in live]
