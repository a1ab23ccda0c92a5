"""The geometric detector: objects standing on the frame's support plane, found without any
training, and their category from the instance classifier checked against metric size.

Steps (:class:`GeometricSettings` holds every threshold):

1. Planes by RANSAC on a sample of the back-projected depth (:mod:`spdpose.detect.planes`):
   the support is the largest plane facing up, the walls are the other large ones.
2. Candidates: points 1-42 cm over the support, off the walls, over the table
   (:func:`spdpose.detect.segments.candidate_pixels`).
3. Clusters of the candidates: connected pixels cut at depth jumps (or Euclidean clusters,
   Open3D ``cluster_dbscan``). A cluster wider than any object (objects joined by the table's
   back ledge or a wall's foot) loses its largest plane and is clustered again.
4. Pieces that cannot be objects are dropped before joining (too tall: walls, furniture; too
   wide; standing flat boards), the pieces of one object joined (a mug's inside and outside, a
   laptop's keyboard and screen), and what is left filtered (few points, flat on the table,
   not standing on it). A laptop's lid seen alone gets its keyboard (black keys give the depth
   camera little to see) from where it must lie: in front of the lid, on the table.
5. Each instance's mask (its pixels, grown over the depth-edge pixels beside them and the
   depth holes inside its outline) gets its category from the instance classifier's
   probabilities times a metric size likelihood (:mod:`spdpose.detect.categorise`); an instance
   whose score is below the threshold is rejected (a box, a book), not forced into a category.
   Detections of one category that are pieces of one object are joined; a bowl's mask gets
   its floor and a laptop's the front of its keyboard, too low over the table to be
   candidates.

When no support plane is found the detector cannot say anything: :meth:`detect` raises
:class:`NoSupportPlane`, so that the caller can warn and use another detector.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.detect.categorise import categorise, classifier_probabilities, size_likelihoods
from spdpose.detect.classifier import InstanceClassifier, load_classifier
from spdpose.detect.detection import Detection
from spdpose.detect.footprint import FootprintSettings, footprint_parts
from spdpose.detect.laptop import is_lid, lid_over_edge, with_keyboard
from spdpose.detect.planes import find_planes, standing_extent, support_and_walls
from spdpose.detect.segments import (
    SceneGeometry,
    Segment,
    candidate_pixels,
    clusters,
    grid_clusters,
    join,
    merge_segments,
    pixel_points,
    plane_basis,
    segments_of,
    standing_flat,
    subset,
)
from spdpose.errors import InputError
from spdpose.geometry.camera import Intrinsics
from spdpose.models import default_geometric_classifier
from spdpose.pipeline.preprocess import mask_bbox

KIND = "geometric"
#: Why a piece is scenery, not an object (what an object on a shelf may stand on).
TOO_TALL = "too tall (a wall or furniture)"
TOO_WIDE = "too wide"
BOARD = "a standing flat board"
FLAT = "flat on the table"
#: Categories whose masks take the low points inside their outline (:func:`floor_mask`).
FLOORED = ("bowl", "laptop")


class NoSupportPlane(InputError):
    """The frame shows no plane to stand on (no table, a top-down wall...): the geometric
    detector finds nothing, the caller should use another detector.
    """

    def __init__(self, detail: str = "no support plane (table) found in the depth"):
        super().__init__(None, detail)


@dataclass(frozen=True)
class GeometricSettings:
    """Thresholds of the geometric detector (lengths in metres).

    Attributes:
        work_stride: the geometry works on every n-th pixel in both directions (the masks come
            back at full resolution); the pixel counts below are at that resolution.
        sample_stride: RANSAC sees every n-th of those pixels in both directions.
        plane_distance_m: RANSAC inlier distance; also what counts as the table.
        max_planes, ransac_iterations: planes taken off the frame, largest first, and RANSAC
            iterations per plane.
        min_up: a support plane's normal has at least this component along the camera's up.
        wall_extent_m: a non-up plane at least this large is a wall.
        min_height_m, max_height_m: candidate points' heights over the support.
        wall_band_m: candidates keep this far off a wall.
        footprint_margin_m: how far outside the table's visible points an object may reach.
        max_depth_m: depth beyond this is ignored.
        clustering: ``grid`` (connected pixels, cut where the depth jumps by more than
            ``cluster_eps_m`` or ``edge_relative`` times the depth: fast) or ``dbscan``
            (Euclidean clusters of radius ``cluster_eps_m``, Open3D ``cluster_dbscan``:
            bridges small depth holes, about 1.5x slower per frame).
        max_width_m: a piece wider than this on the table is no object of the six.
        min_pixels: pieces smaller than this (px) are noise.
        min_points, min_top_m, max_top_m, max_base_m: an object has this many pixels with
            depth, its top is between min_top_m and max_top_m, its bottom reaches down to
            max_base_m over the table.
        flat_ratio, board_max_m: a piece whose thinnest extent is below flat_ratio times its
            middle one (at least 8 cm), and whose largest is below board_max_m, is a standing
            board (a laptop's screen is larger).
        lying_cos: a flat piece whose thinnest axis has a |cos| with the table's normal above
            this (within about 25 degrees of it) lies on the table (a keyboard seen with its
            lid edge-on, a book): it is no standing board and no lid.
        lid_min_m: a standing flat piece at least this long is tested as a laptop's lid (a
            keyboard in front of it, :func:`spdpose.detect.laptop.with_keyboard`): a board
            shorter than ``board_max_m`` with one is a lid that the image's border or another
            object cuts, or a small laptop's.
        merge_pieces: detections of one category that are pieces of one object are joined
            (:func:`merge_pieces`).
        grow_px: masks grow this many pixels over candidate pixels cut off by depth edges.
        floor_min_m: a bowl's or a laptop's mask also fills its outline with the points more
            than this over the table (a bowl's floor, a keyboard's front, the lowest
            millimetres of a wall: too low to be candidates; inside the outline of an upright
            bowl or an open laptop every pixel is the object, so 0 takes them all); None: it
            does not.
        plate_min_m: a piece flat on the table at least this wide (a keyboard plate) is a
            laptop when a lid stands on one of its edges
            (:func:`spdpose.detect.laptop.lid_over_edge`); None: it is not tested.
        keyboard_min_m: a laptop's keyboard is at least this high over the table; a lid with
            nothing of a keyboard in front of it (such points or depth holes) is a board.
        footprint: how a segment is split into the objects its footprint on the table
            shows (:mod:`spdpose.detect.footprint`).
        categoriser: ``size`` (the classifier's probability times the size likelihood,
            :mod:`spdpose.detect.categorise`) or ``classifier`` (its probability alone).
        seed: RANSAC's seed.
    """

    work_stride: int = 2
    sample_stride: int = 4
    plane_distance_m: float = 0.012
    max_planes: int = 4
    ransac_iterations: int = 200
    min_up: float = 0.3
    wall_extent_m: float = 0.8
    min_height_m: float = 0.01
    max_height_m: float = 0.5
    wall_band_m: float = 0.02
    footprint_margin_m: float = 0.10
    max_depth_m: float = 4.0
    cluster_eps_m: float = 0.012
    clustering: str = "grid"
    edge_relative: float = 0.015
    max_width_m: float = 0.55
    min_pixels: int = 4
    min_points: int = 40
    min_top_m: float = 0.022
    max_top_m: float = 0.42
    max_base_m: float = 0.04
    flat_ratio: float = 0.17
    board_max_m: float = 0.2
    lying_cos: float = 0.9
    lid_min_m: float = 0.12
    merge_pieces: bool = True
    floor_min_m: float | None = 0.0
    grow_px: int = 2
    keyboard_min_m: float = 0.004
    plate_min_m: float | None = 0.15
    categoriser: str = "size"
    footprint: FootprintSettings = FootprintSettings()
    seed: int = 0


def scene_geometry(depth_m: np.ndarray, intrinsics: Intrinsics, s: GeometricSettings
                   ) -> SceneGeometry | None:
    """The frame's support plane, walls and candidate pixels; None without a support plane.

    Args:
        depth_m: (H, W) float, metres (0 = missing).
    """
    points = pixel_points(depth_m, intrinsics)
    valid = (depth_m > 0) & (depth_m < s.max_depth_m)
    st = s.sample_stride
    grid, grid_valid = points[::st, ::st], valid[::st, ::st]
    planes = find_planes(grid[grid_valid], distance_m=s.plane_distance_m,
                         max_planes=s.max_planes, iterations=s.ransac_iterations, seed=s.seed)
    support, walls = support_and_walls(
        planes, min_up=s.min_up, wall_extent_m=s.wall_extent_m,
        extent=lambda p, table: standing_extent(p, grid, grid_valid, table,
                                                distance_m=s.plane_distance_m))
    if support is None:
        return None
    heights, candidate = candidate_pixels(
        points, valid, support, walls, min_height_m=s.min_height_m,
        max_height_m=s.max_height_m, table_m=s.plane_distance_m, wall_band_m=s.wall_band_m,
        footprint_margin_m=s.footprint_margin_m)
    return SceneGeometry(support, walls, points, valid, heights, candidate, intrinsics)


def not_a_piece(seg: Segment, s: GeometricSettings) -> str | None:
    """Why a segment cannot be an object or a piece of one (None if it can): dropped before
    joining, so that it does not join objects.
    """
    if seg.top > s.max_top_m:
        return TOO_TALL
    if seg.diam > s.max_width_m:
        return TOO_WIDE
    if len(seg.points) >= s.min_points and seg.top >= s.min_top_m:
        e = seg.extents
        # A board is wide both ways and thin; a bottle's or can's visible half is not.
        if (e[1] >= 0.08 and e[0] < s.board_max_m
                and standing_flat(seg, s.flat_ratio, s.lying_cos)):
            return BOARD
    return None


def columns_below(seg: Segment, look_px: int) -> list[tuple[int, int, slice]]:
    """Per image column of the segment: the column, its lowest pixel's row, and the rows of
    the ``look_px`` pixels below it.
    """
    ys, xs = np.divmod(seg.pixels, seg.shape[1])
    order = np.lexsort((-ys, xs))  # per column, the lowest pixel first
    first = np.r_[True, xs[order][1:] != xs[order][:-1]]
    cols, bottoms = xs[order][first], ys[order][first]
    return [(int(x), int(y), slice(y + 1, min(y + 1 + look_px, seg.shape[0])))
            for x, y in zip(cols, bottoms, strict=True)]


def hidden_below(seg: Segment, geo: SceneGeometry, *, look_px: int = 4,
                 nearer_m: float = 0.01) -> bool:
    """Whether the segment's lower part is hidden: in most image columns, the pixels just
    below its lowest pixel show something nearer to the camera, or something else standing on
    the table (an object behind a bowl shows only its top).
    """
    z = geo.points[..., 2]
    own = seg.mask
    hidden = seen = 0
    for x, y, below in columns_below(seg, look_px):
        zb, cb, ob = z[below, x], geo.candidate[below, x], own[below, x]
        if zb.size == 0 or not (zb > 0).any():
            continue
        seen += 1
        hidden += bool(((zb > 0) & (zb < z[y, x] - nearer_m)).any() or (cb & ~ob).any())
    return seen > 0 and hidden >= 0.5 * seen


def step_height(seg: Segment, geo: SceneGeometry, scenery: np.ndarray, *, look_px: int = 4,
                nearer_m: float = 0.01, min_step_m: float = 0.04) -> float:
    """The height of the scenery the segment stands on (0: the table): when its base is at
    least ``min_step_m`` over the table and, in most of its image columns, the pixels just
    below its lowest pixel are ``scenery`` (pieces too wide or tall to be objects: a shelf,
    the table's back ledge) and no nearer to the camera (a ledge's face in front of the
    object would be an occluder, whose top says nothing of the object's base), the height of
    that scenery's highest points just below the object (a shelf's top, seen from above, or
    its face's upper edge).

    Args:
        scenery: (H, W) bool.

    Returns:
        m.
    """
    if seg.base < min_step_m:
        return 0.0
    z = geo.points[..., 2]
    tops = []  # per column standing on scenery, the highest scenery point just below
    seen = 0
    for x, y, below in columns_below(seg, look_px):
        zb, sb, hb = z[below, x], scenery[below, x], geo.heights[below, x]
        ok = zb > 0
        if not ok.any():
            continue
        seen += 1
        if sb[ok].mean() > 0.5 and not (zb[ok] < z[y, x] - nearer_m).any():
            tops.append(float(hb[ok & sb].max()))
    return float(np.median(tops)) if seen > 0 and len(tops) > 0.5 * seen else 0.0


def not_an_object(seg: Segment, geo: SceneGeometry, s: GeometricSettings) -> str | None:
    """Why a joined segment is not an object standing on the table (None if it is)."""
    if len(seg.points) < s.min_points:
        return "too few points"
    if seg.top < s.min_top_m:
        return FLAT
    if seg.base > s.max_base_m and not hidden_below(seg, geo):
        return "does not stand on the table"
    return not_a_piece(seg, s)


def instance_mask(seg: Segment, candidate: np.ndarray, valid: np.ndarray, grow_px: int,
                  free: np.ndarray) -> np.ndarray:
    """A segment's pixels grown ``grow_px`` steps over the candidate pixels beside it (those a
    depth edge cut off) and filled inside its outline (the convex hull of its pixels) with the
    depth holes (a black keyboard, a glossy rim) and the ``free`` pixels.

    Args:
        candidate, valid: (H, W) bool.
        free: (H, W) bool, pixels no other object claims that may fill the outline (a bowl's
            inside cut off at its rim).

    Returns:
        (H, W) bool.
    """
    m = seg.mask.astype(np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(grow_px):
        m = np.where(candidate, cv2.dilate(m, kernel), m)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if contours:
        hull = np.zeros_like(m)
        cv2.fillPoly(hull, [cv2.convexHull(np.concatenate(contours))], 1)
        m = np.where((~valid | free) & (hull > 0), 1, m)
    return m.astype(bool)


def cluster(points: np.ndarray, pixels: np.ndarray, s: GeometricSettings) -> np.ndarray:
    """(H, W) int32 instance labels of the ``pixels`` (0: none), by ``s.clustering``."""
    if s.clustering == "dbscan":
        return clusters(points, pixels, eps_m=s.cluster_eps_m, stride=1)
    return grid_clusters(points[..., 2], pixels, relative=s.edge_relative,
                         absolute_m=s.cluster_eps_m)


def split_wide(seg: Segment, geo: SceneGeometry, s: GeometricSettings,
               depth: int = 2) -> list[Segment]:
    """The objects in a segment too wide to be one: what joins them is mostly a plane (the
    table's back ledge, a wall's foot, boards leaning on the wall), so the largest plane of the
    segment's points is taken off (when it is wide, ``max_width_m``) and the rest clustered
    again, down to ``depth`` planes.
    """
    planes = find_planes(seg.points[:: max(1, len(seg.points) // 3000)],
                         distance_m=s.plane_distance_m, max_planes=1, min_fraction=0.15,
                         iterations=100, seed=s.seed)
    if not planes or planes[0].extent_m < s.max_width_m:
        return []
    keep = np.zeros(geo.valid.size, bool)
    keep[seg.pixels[np.abs(planes[0].height(seg.points)) > s.plane_distance_m]] = True
    parts = segments_of(cluster(geo.points, keep.reshape(geo.valid.shape), s), geo.points,
                        geo.heights, geo.support, s.min_pixels)
    out = []
    for part in parts:
        out.append(part)
        if depth > 1 and part.diam > s.max_width_m and part.top <= s.max_top_m:
            out.extend(split_wide(part, geo, s, depth - 1))
    return out


def split_footprint(seg: Segment, s: GeometricSettings) -> list[Segment]:
    """A segment as the objects its footprint on the table shows
    (:func:`spdpose.detect.footprint.footprint_parts`): two bowls side by side, a mug behind a
    bowl; the segment itself when it shows one (or when it is too tall or wide to be objects).
    """
    if len(seg.points) < s.min_points or seg.top > s.max_top_m or seg.diam > s.max_width_m:
        return [seg]
    if standing_flat(seg, s.flat_ratio, s.lying_cos):
        # A standing flat piece is one board or lid (objects side by side are not flat
        # together); its footprint, a leaning lid's shadow on the table, would split it.
        return [seg]
    parts = footprint_parts(seg.xy, s.footprint)
    if parts.max() == 0:
        return [seg]
    return [subset(seg, parts == k) for k in range(int(parts.max()) + 1) if (parts == k).any()]


def segments_on_support(geo: SceneGeometry, s: GeometricSettings
                        ) -> tuple[list[Segment], list[tuple[Segment, str]]]:
    """The object segments of a frame and the rejected ones with the reason."""
    labels = cluster(geo.points, geo.candidate, s)
    segs = segments_of(labels, geo.points, geo.heights, geo.support, s.min_pixels)
    wide = [g for g in segs if g.diam > s.max_width_m and g.top <= s.max_top_m]
    for seg in wide:
        segs.extend(split_wide(seg, geo, s))
    segs = [part for seg in segs for part in split_footprint(seg, s)]
    rejected: list[tuple[Segment, str]] = []
    pieces = []
    for seg in segs:
        why = not_a_piece(seg, s)
        if (why == BOARD and is_lid(seg, min_length_m=s.lid_min_m, flat_ratio=s.flat_ratio,
                                    lying_cos=s.lying_cos)
                and with_keyboard(seg, geo, min_height_m=s.keyboard_min_m) is not None):
            why = None  # a lid seen in part: it gets its keyboard once the pieces are joined
        if why:
            rejected.append((seg, why))
        else:
            pieces.append(seg)
    merged = merge_segments(pieces)
    for k, seg in enumerate(merged):
        if seg is not None and is_lid(seg, min_length_m=s.lid_min_m, flat_ratio=s.flat_ratio,
                                      lying_cos=s.lying_cos):
            # Other objects standing in front of or behind the lid are no keyboard (pieces of
            # the keyboard itself are low: most of their points within 1.5 cm of the table).
            others = np.zeros(geo.valid.size, bool)
            for other in merged:
                if (other is not None and other is not seg and other.top > 0.05
                        and np.median(other.heights) > 0.015):
                    others[other.pixels] = True
            laptop = with_keyboard(seg, geo, min_height_m=s.keyboard_min_m, others=others)
            if laptop is None:
                rejected.append((seg, f"{BOARD} (no keyboard in front)"))
                merged[k] = None
                continue
            merged[k] = laptop
            # Pieces of the keyboard found on their own are now part of the laptop.
            inside = np.zeros(seg.mask.size, bool)
            inside[laptop.pixels] = True
            inside[laptop.holes] = True
            for j, other in enumerate(merged):
                if j != k and other is not None and inside[other.pixels].mean() > 0.5:
                    merged[j] = None
    kept = []
    for seg in (g for g in merged if g is not None):
        why = not_an_object(seg, geo, s)
        if why:
            rejected.append((seg, why))
        else:
            kept.append(seg)
    if s.plate_min_m is not None:
        kept, rejected = plates_with_lids(kept, rejected, geo, s)
    scenery = np.zeros(geo.valid.shape, bool)
    for seg, why in rejected:
        if why in (TOO_WIDE, TOO_TALL):
            scenery.flat[seg.pixels] = True
    for seg in kept:
        seg.step_m = step_height(seg, geo, scenery)
    return kept, rejected


def plates_with_lids(kept: list[Segment], rejected: list[tuple[Segment, str]],
                     geo: SceneGeometry, s: GeometricSettings
                     ) -> tuple[list[Segment], list[tuple[Segment, str]]]:
    """The keyboard plates among the pieces rejected as flat on the table that have a lid
    standing on an edge (:func:`spdpose.detect.laptop.lid_over_edge`), moved to the kept
    segments with the lid's points; what no kept segment claims may be a lid.
    """
    free = geo.candidate.copy()
    for seg in kept:
        free.flat[seg.pixels] = False
    kept, still = list(kept), []
    for seg, why in rejected:
        laptop = None
        if why == FLAT and seg.diam >= s.plate_min_m:
            laptop = lid_over_edge(seg, geo, free)
        if laptop is not None and not_an_object(laptop, geo, s) is None:
            kept.append(laptop)
            free.flat[laptop.pixels] = False
        else:
            still.append((seg, why))
    return kept, still


def working_frame(depth_m: np.ndarray, intrinsics: Intrinsics, stride: int
                  ) -> tuple[np.ndarray, Intrinsics]:
    """Every ``stride``-th pixel of a depth map and the camera of that image: its pixel
    (u, v) is the frame's pixel (stride u, stride v).
    """
    small = np.asarray(depth_m, np.float32)[::stride, ::stride]
    return small, Intrinsics(intrinsics.fx / stride, intrinsics.fy / stride,
                             intrinsics.cx / stride, intrinsics.cy / stride)


def segment_of_mask(geo: SceneGeometry, mask: np.ndarray) -> Segment | None:
    """The segment of a given mask's pixels with depth over the table (for categorising given
    masks the way the detector's own are); None when none has depth.

    Args:
        mask: (H, W) bool at the geometry's resolution.
    """
    pixels = np.flatnonzero((mask & geo.valid).ravel())
    if len(pixels) < 3:
        return None
    p = geo.points.reshape(-1, 3)[pixels].astype(np.float64)
    return Segment(pixels, mask.shape, p, geo.heights.ravel()[pixels].astype(np.float64),
                   p @ plane_basis(geo.support.normal).T)


def propose(depth_m: np.ndarray, intrinsics: Intrinsics, s: GeometricSettings
            ) -> tuple[list[tuple[np.ndarray, Segment]], dict]:
    """Class-agnostic proposals: what stands on the support plane.

    Args:
        depth_m: (H, W) float metres (0 = missing).

    Returns:
        (mask (H, W) bool, its segment at the working resolution) per proposal, largest
        first (none without a support plane); and what the frame showed: ``support`` (None
        when there is none), ``walls``, ``rejected`` (segment, why) pairs.
    """
    st = s.work_stride
    geo = scene_geometry(*working_frame(depth_m, intrinsics, st), s)
    if geo is None:
        return [], {"support": None, "walls": [], "rejected": []}
    kept, rejected = segments_on_support(geo, s)
    out = []
    claimed = np.zeros(geo.valid.shape, bool)
    for seg in kept:
        claimed |= seg.mask
    # What may fill an outline: candidates no object took (a bowl's inside cut off at its
    # rim). Table pixels do not: inside a mug's handle or around a camera's lens they
    # put the table into the object's points and cost pose accuracy on held-out frames.
    free = geo.candidate & ~claimed
    for seg in sorted(kept, key=lambda g: -len(g.pixels)):
        mask = instance_mask(seg, geo.candidate, geo.valid, s.grow_px, free)
        out.append((full_resolution(mask, depth_m.shape), seg))
    return out, {"support": geo.support, "walls": geo.walls, "rejected": rejected,
                 "geometry": geo, "claimed": claimed}


def full_resolution(mask: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """A working-resolution mask at the frame's ``shape`` (H, W), bool."""
    if mask.shape == tuple(shape):
        return mask
    return cv2.resize(mask.astype(np.uint8), (shape[1], shape[0]),
                      interpolation=cv2.INTER_NEAREST).astype(bool)


def floor_mask(seg: Segment, geo: SceneGeometry, claimed: np.ndarray, s: GeometricSettings,
               shape: tuple[int, int]) -> np.ndarray:
    """The mask of a segment taken for a bowl or a laptop: its outline filled also with the
    points less than a centimetre over the table (no candidates): a bowl's floor, the front of
    a laptop's keyboard, the wall's lowest millimetres. Without them the network sees a bowl
    without a bottom, a lid without its keyboard, and its box comes out too low or turned.

    Args:
        claimed: (h, w) bool at the working resolution, the pixels of every proposal.
        shape: the frame's (H, W).

    Returns:
        (H, W) bool.
    """
    floor = geo.valid & (geo.heights > s.floor_min_m)
    mask = instance_mask(seg, geo.candidate, geo.valid, s.grow_px,
                         (geo.candidate | floor) & ~claimed)
    return full_resolution(mask, shape)


def merge_pieces(found: list[tuple[Detection, Segment]], s: GeometricSettings
                 ) -> list[tuple[Detection, Segment]]:
    """Detections that are pieces of one object, joined: of one category, touching in the
    image, their joined footprint one object (:func:`footprint_parts`) and as plausible a size
    for the category as the larger piece's (two bowls side by side are two footprints, two
    cans side by side too wide for a can).

    Args:
        found: (detection, its segment) pairs, best score first.

    Returns:
        The pairs with the pieces joined (the mask their union, the score the better one).
    """
    found = list(found)
    kernel = np.ones((5, 5), np.uint8)
    i = 0
    while i < len(found):
        a, sa = found[i]
        near = cv2.dilate(a.mask.astype(np.uint8), kernel).astype(bool)
        for j in range(i + 1, len(found)):
            b, sb = found[j]
            if b.category != a.category or not (near & b.mask).any():
                continue
            both = replace(join(sa, sb), step_m=min(sa.step_m, sb.step_m))
            if footprint_parts(both.xy, s.footprint).max() > 0:
                continue
            k = CATEGORIES.index(a.category)
            larger = sa if len(sa.points) >= len(sb.points) else sb
            if (size_likelihoods(both.top - both.step_m, both.diam)[k]
                    < size_likelihoods(larger.top - larger.step_m, larger.diam)[k] - 1e-9):
                continue
            mask = a.mask | b.mask
            found[i] = (replace(a, mask=mask, bbox=mask_bbox(mask)), both)
            del found[j]
            break
        else:
            i += 1
    return found


class GeometricDetector:
    """Objects standing on the support plane, categorised by the instance classifier.

    Implements the :class:`spdpose.detect.detection.Segmenter` protocol.

    Args:
        classifier: the instance classifier or its file; None: the bundled one
            (:func:`spdpose.models.default_geometric_classifier`).
        settings: the thresholds.
        score_threshold: default minimum class probability of a detection.
    """

    needs_depth = True

    def __init__(self, classifier: InstanceClassifier | str | Path | None = None, *,
                 settings: GeometricSettings | None = None, score_threshold: float = 0.3,
                 threads: int = 0):
        if classifier is None:
            classifier = default_geometric_classifier()
            if classifier is None:
                raise InputError(None, "this installation has no bundled instance classifier "
                                 "for the geometric detector")
        if not isinstance(classifier, InstanceClassifier):
            classifier = load_classifier(classifier, threads=threads)
        self.classifier = classifier
        self.settings = settings or GeometricSettings()
        self.default_score_threshold = float(score_threshold)
        #: What the last :meth:`detect` saw (plane, rejected segments), for diagnostics.
        self.last: dict = {}

    def info(self) -> dict:
        """Detector identity for result documents."""
        # Its only model file is the classifier's: that file's hash identifies the detector.
        return {"kind": KIND, "name": "geometric", "sha256": self.classifier.sha256,
                "settings": asdict(self.settings), "classifier": self.classifier.info()}

    def propose(self, depth_m: np.ndarray, intrinsics: Intrinsics
                ) -> list[tuple[np.ndarray, Segment]]:
        """Class-agnostic proposals (:func:`propose`); what the frame showed goes to
        :attr:`last`.

        Raises:
            NoSupportPlane: the depth shows no support plane.
        """
        out, self.last = propose(depth_m, intrinsics, self.settings)
        if self.last["support"] is None:
            raise NoSupportPlane()
        return out

    def detect(self, rgb: np.ndarray, depth_m: np.ndarray | None = None, *,
               score_threshold: float | None = None, max_objects: int | None = None,
               intrinsics: Intrinsics | None = None) -> list[Detection]:
        """Detections of one frame, best score first.

        Args:
            rgb: (H, W, 3) uint8 RGB; depth_m: (H, W) float metres (0 = missing); required.
            intrinsics: the camera; required.
            score_threshold: minimum score; None: :attr:`default_score_threshold`.

        Raises:
            NoSupportPlane: the depth shows no support plane.
        """
        if depth_m is None or intrinsics is None:
            raise InputError(None, "the geometric detector needs the depth and the intrinsics")
        if score_threshold is None:
            score_threshold = self.default_score_threshold
        proposals = self.propose(depth_m, intrinsics)
        if not proposals:
            return []
        # A segment has pixels, so its mask is never empty.
        dets = [Detection(k, CATEGORIES[0], 1.0, mask, mask_bbox(mask))
                for k, (mask, _) in enumerate(proposals, start=1)]
        probs = classifier_probabilities(self.classifier, rgb, depth_m, intrinsics, dets)
        if self.settings.categoriser == "classifier":
            likes = np.ones_like(probs)
        else:
            # An object on a shelf is as tall as its top over the shelf.
            likes = np.stack([size_likelihoods(seg.top - seg.step_m, seg.diam)
                              for _, seg in proposals])
        out = []
        rejected = self.last["rejected"]
        for det, (_, seg), (category, score) in zip(dets, proposals, categorise(probs, likes),
                                                    strict=True):
            if score < score_threshold:
                rejected.append((seg, f"no category ({category} {score:.2f})"))
                continue
            if category in FLOORED and self.settings.floor_min_m is not None:
                mask = floor_mask(seg, self.last["geometry"], self.last["claimed"],
                                  self.settings, depth_m.shape)
                det = replace(det, mask=mask, bbox=mask_bbox(mask))
            out.append((replace(det, category=category, score=score), seg))
        out.sort(key=lambda p: -p[0].score)
        if self.settings.merge_pieces:
            out = merge_pieces(out, self.settings)
        out = [d for d, _ in out]
        return [replace(d, instance_id=k) for k, d in enumerate(out[:max_objects], start=1)]
