"""A laptop seen by a depth camera: its lid, and the keyboard the camera barely sees.

Black keys return little depth, so a laptop often shows up as its lid alone, a flat piece that
looks like a standing board. What makes it a laptop is the keyboard in front of it, which these
functions place where it must lie and collect (its raised points and its depth holes).

Points are in the camera frame, metres.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from spdpose.detect.segments import (
    SceneGeometry,
    Segment,
    join,
    percentiles,
    plane_basis,
    standing_flat,
)
from spdpose.geometry.camera import project


def is_lid(seg: Segment, *, min_length_m: float, flat_ratio: float, lying_cos: float) -> bool:
    """Whether a segment looks like a laptop's open lid alone: flat (its thinnest extent below
    ``flat_ratio`` times its middle one), at least ``min_length_m`` long, standing on the table
    (its base on it, and its thinnest axis no nearer to the table's normal than ``lying_cos``,
    a |cos|: a piece lying flat is no lid).
    """
    return bool(seg.extents[0] >= min_length_m and seg.base < 0.03
                and standing_flat(seg, flat_ratio, lying_cos))


def keyboard_pixels(lid: Segment, geo: SceneGeometry, *, min_height_m: float,
                    side: int = 1) -> np.ndarray:
    """The pixels of the keyboard beside a laptop's lid, (H, W) bool.

    A black keyboard gives the depth camera little to see, so the keyboard is placed where it
    must be: on the table, against the lid's bottom edge on one ``side`` of it (1: the camera's
    side, -1: the far side), as wide as the lid and as deep as the lid is long. Its pixels are
    those with points there between ``min_height_m`` and 5 cm over the table, and those without
    depth inside its outline in the image.
    """
    n_t = geo.support.normal
    centred = lid.points - lid.points.mean(axis=0)
    _, vecs = np.linalg.eigh(centred.T @ centred)
    normal = vecs[:, 0]
    if side * (normal @ -lid.points.mean(axis=0)) < 0:
        normal = -normal
    forward = normal - (normal @ n_t) * n_t
    if np.linalg.norm(forward) < 0.2:  # a lid lying flat: nothing in front of it
        return np.zeros(geo.valid.shape, bool)
    forward /= np.linalg.norm(forward)
    across = np.cross(n_t, forward)
    low = lid.points[lid.heights < lid.base + 0.02]
    base = low.mean(axis=0)
    half = 0.5 * float(np.ptp(low @ across)) + 0.01
    depth = max(float(lid.extents[1]), 0.7 * float(lid.extents[0])) + 0.02
    rel = geo.points - base
    along, side = rel @ forward, rel @ across
    inside = (np.abs(side) <= half) & (along >= 0) & (along <= depth)
    # The keyboard is above the table (a few millimetres at least); the table's own points in
    # front of a board leaning on nothing are no keyboard.
    pixels = geo.valid & inside & (geo.heights < 0.05) & (geo.heights > min_height_m)
    corners = np.array([base + a * forward + b * across
                        for a, b in ((0, -half), (0, half), (depth, half), (depth, -half))])
    if np.all(corners[:, 2] > 0):
        outline = np.zeros(geo.valid.shape, np.uint8)
        uv = np.round(project(corners, geo.intrinsics)).astype(np.int32)
        cv2.fillConvexPoly(outline, uv, 1)
        pixels |= (outline > 0) & ~geo.valid
    return pixels


def with_keyboard(lid: Segment, geo: SceneGeometry, *, min_height_m: float,
                  others: np.ndarray | None = None) -> Segment | None:
    """A laptop's lid with its keyboard (:func:`keyboard_pixels`) joined, on the side of the lid
    where more of a keyboard lies (the camera sees the screen or the lid's back); None when
    nothing of a keyboard lies on either side (a board).

    Args:
        others: (H * W,) bool, pixels of other objects, never keyboard.
    """
    sides = [keyboard_pixels(lid, geo, min_height_m=min_height_m, side=side).ravel()
             for side in (1, -1)]
    for board in sides:
        board[lid.pixels] = False
        if others is not None:
            board &= ~others
    board = max(sides, key=lambda b: int(b.sum()))
    if not board.any():
        return None
    with_depth = np.flatnonzero(board & geo.valid.ravel())
    holes = np.flatnonzero(board & ~geo.valid.ravel())
    out = lid
    if len(with_depth):
        p = geo.points.reshape(-1, 3)[with_depth].astype(np.float64)
        out = join(lid, Segment(with_depth, lid.shape, p,
                                geo.heights.ravel()[with_depth].astype(np.float64),
                                p @ plane_basis(geo.support.normal).T))
    return replace(out, holes=np.concatenate([out.holes, holes]))


def lid_over_edge(plate: Segment, geo: SceneGeometry, free: np.ndarray, *,
                  min_cover: float = 0.6, min_points: int = 20, max_lean_deg: float = 50.0,
                  fit_m: float = 0.015, thin_ratio: float = 0.35, min_height_m: float = 0.04,
                  max_height_m: float = 0.4) -> Segment | None:
    """A keyboard plate with the lid standing on one of its edges, or None.

    A laptop seen from its side, or its lid from behind at a grazing angle, shows a plate
    a centimetre or two thick (too low to stand out) and, of the lid, a sliver that depth
    edges cut into pieces too small to keep. The sliver's points still say what it is: they
    rise behind one edge of the plate (the hinge), spread along most of it, and lie in one
    thin plane leaning back by at most ``max_lean_deg`` (a lid opens 85-135 degrees). An
    object standing beside a plate spans a small part of its edge and is no plane.

    Args:
        plate: a low flat segment (the keyboard); free: (H, W) bool, the pixels no object
            kept by the detector claims.
        min_cover: the share of the edge's length the lid's points must span (1 cm bins).
        min_points: the fewest lid points (at the geometry's resolution).
        fit_m, thin_ratio: the lid's points lie within this RMS distance of their plane, m,
            and within this share of their spread across it (its narrower side).
        min_height_m, max_height_m: the heights over the table of the lid's points, m.

    Returns:
        The plate with the lid's points joined.
    """
    xy = plate.xy
    c0 = xy.mean(axis=0)
    _, axes = np.linalg.eigh(np.cov((xy - c0).T))
    q = (xy - c0) @ axes
    lo, hi = percentiles(q, (2, 98))
    tall = np.flatnonzero((free & geo.valid & (geo.heights > min_height_m)
                           & (geo.heights < max_height_m)).ravel())
    if len(tall) < min_points:
        return None
    p = geo.points.reshape(-1, 3)[tall].astype(np.float64)
    h = geo.heights.ravel()[tall].astype(np.float64)
    txy = p @ plane_basis(geo.support.normal).T
    qt = (txy - c0) @ axes
    lean = np.tan(np.radians(max_lean_deg))
    max_tilt = np.sin(np.radians(max_lean_deg))  # |cos| of the lid's normal with the table's
    best, best_cover = None, min_cover
    for ax in (0, 1):
        length = max(float(hi[1 - ax] - lo[1 - ax]), 0.01)
        along = qt[:, 1 - ax]
        for edge, sign in ((hi[ax], 1.0), (lo[ax], -1.0)):
            out = sign * (qt[:, ax] - edge)  # behind the edge, away from the plate
            on = ((out > -0.04) & (out < 0.03 + lean * h) & (along > lo[1 - ax] - 0.02)
                  & (along < hi[1 - ax] + 0.02))
            if on.sum() < min_points:
                continue
            bins = np.unique(np.floor((along[on] - lo[1 - ax]) / 0.01))
            cover = len(bins) * 0.01 / length
            if cover < best_cover:
                continue
            # The lid is a plane: thin against its width, leaning back at most max_lean_deg.
            c = p[on] - p[on].mean(axis=0)
            var, vecs = np.linalg.eigh(c.T @ c / len(c))
            spread = np.sqrt(np.clip(var, 0.0, None))
            if (spread[0] <= fit_m and spread[0] <= thin_ratio * spread[1]
                    and abs(float(vecs[:, 0] @ geo.support.normal)) <= max_tilt):
                best, best_cover = on, cover
    if best is None:
        return None
    lid = Segment(tall[best], plate.shape, p[best], h[best], txy[best])
    return join(plate, lid)
