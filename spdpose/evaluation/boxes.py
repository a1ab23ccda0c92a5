"""3D IoU of NOCS boxes in the three modes ``legacy``, ``fixed`` and ``exact``.

A box is given the way the NOCS evaluation gives it: a (4, 4) similarity ``sRT`` (scale times
rotation, translation in metres) mapping the NOCS frame to the camera, and the box's size per axis
in NOCS units. Its corners are ``sRT`` applied to ``(+-size_x/2, +-size_y/2, +-size_z/2)``.

- ``legacy`` reproduces the routine the published tables were computed with. Its corners are kept
  as a 3 x 8 array and the min/max are taken over the coordinate axis instead of the corner axis,
  so it intersects two 8-dimensional "boxes" made of per-corner extremes. The corner order
  matters to it and is therefore the published one (see :func:`box_corners`).
- ``fixed`` takes the min/max over the corners: the IoU of the axis-aligned boxes around the two
  sets of rotated corners.
- ``exact`` is the IoU of the oriented boxes themselves: the volume of their intersection (a
  convex polyhedron) over the volume of their union.

All functions are vectorised over a leading axis of N box pairs.
"""

from __future__ import annotations

import numpy as np

#: The IoU modes, in the order the CLI lists them.
IOU_MODES: tuple[str, ...] = ("legacy", "fixed", "exact")

#: Rotations about y tried for symmetric objects (the prediction is rotated, the best IoU kept).
N_SYMMETRY_ROTATIONS = 20

#: Corner signs in the published order; ``legacy`` pairs corner k of one box with corner k of
#: the other, so this order is part of its definition.
_CORNER_SIGNS = np.array([[+1, +1, +1], [+1, +1, -1], [-1, +1, +1], [-1, +1, -1],
                          [+1, -1, +1], [+1, -1, -1], [-1, -1, +1], [-1, -1, -1]], np.float64)


def box_corners(sizes: np.ndarray) -> np.ndarray:
    """Corners of boxes centred at the origin, in the published order.

    Args:
        sizes: (..., 3) box sizes per axis.

    Returns:
        (..., 8, 3) corner coordinates.
    """
    sizes = np.asarray(sizes, np.float64)
    return 0.5 * sizes[..., None, :] * _CORNER_SIGNS


def transform_points(srt: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply (..., 4, 4) affine transforms to (..., K, 3) points; returns (..., K, 3)."""
    srt = np.asarray(srt, np.float64)
    return np.einsum("...ij,...kj->...ki", srt[..., :3, :3], points) + srt[..., None, :3, 3]


def y_rotations(n: int = N_SYMMETRY_ROTATIONS) -> np.ndarray:
    """(n, 4, 4) homogeneous rotations about y by 2 pi i / n, i = 0..n-1."""
    theta = 2.0 * np.pi * np.arange(n) / float(n)
    c, s = np.cos(theta), np.sin(theta)
    rot = np.zeros((n, 4, 4))
    rot[:, 0, 0] = c
    rot[:, 0, 2] = s
    rot[:, 1, 1] = 1.0
    rot[:, 2, 0] = -s
    rot[:, 2, 2] = c
    rot[:, 3, 3] = 1.0
    return rot


def _ratio(inter: np.ndarray, union: np.ndarray) -> np.ndarray:
    out = np.zeros_like(inter)
    ok = union > 0
    out[ok] = inter[ok] / union[ok]
    return out


def legacy_iou(corners_1: np.ndarray, corners_2: np.ndarray) -> np.ndarray:
    """The published (buggy) IoU of two sets of corners.

    Args:
        corners_1, corners_2: (N, 8, 3) corners in the published order, camera frame.

    Returns:
        (N,) the published routine's value: extremes over x, y, z of each corner, intersected
        as if they were 8-dimensional boxes.
    """
    hi1, lo1 = corners_1.max(axis=-1), corners_1.min(axis=-1)
    hi2, lo2 = corners_2.max(axis=-1), corners_2.min(axis=-1)
    overlap = np.minimum(hi1, hi2) - np.maximum(lo1, lo2)
    inter = np.where(overlap.min(axis=-1) < 0, 0.0, np.prod(overlap, axis=-1))
    union = np.prod(hi1 - lo1, axis=-1) + np.prod(hi2 - lo2, axis=-1) - inter
    return _ratio(inter, union)


def fixed_iou(corners_1: np.ndarray, corners_2: np.ndarray) -> np.ndarray:
    """IoU of the axis-aligned boxes around two sets of corners.

    Args:
        corners_1, corners_2: (N, K, 3) corners, camera frame.

    Returns:
        (N,) intersection over union of the two axis-aligned bounding boxes.
    """
    hi1, lo1 = corners_1.max(axis=-2), corners_1.min(axis=-2)
    hi2, lo2 = corners_2.max(axis=-2), corners_2.min(axis=-2)
    overlap = np.clip(np.minimum(hi1, hi2) - np.maximum(lo1, lo2), 0.0, None)
    inter = np.prod(overlap, axis=-1)
    union = np.prod(hi1 - lo1, axis=-1) + np.prod(hi2 - lo2, axis=-1) - inter
    return _ratio(inter, union)


# --------------------------------------------------------------------------------------------
# Exact oriented boxes
# --------------------------------------------------------------------------------------------

def oriented_box(srt: np.ndarray, sizes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre, axes and half-extents of the boxes ``sRT`` maps the NOCS boxes of ``sizes`` to.

    Args:
        srt: (N, 4, 4) similarity transforms (the columns of the 3x3 block must be orthogonal;
            their lengths are the scales).
        sizes: (N, 3) sizes in NOCS units.

    Returns:
        centres (N, 3) m; axes (N, 3, 3) with unit box axes as columns; half (N, 3) half-extents
        in metres (0 for a degenerate axis).
    """
    srt = np.asarray(srt, np.float64)
    m = srt[:, :3, :3]
    lengths = np.linalg.norm(m, axis=1)
    safe = np.where(lengths > 0, lengths, 1.0)
    axes = m / safe[:, None, :]
    half = 0.5 * lengths * np.abs(np.asarray(sizes, np.float64))
    return srt[:, :3, 3], axes, half


def _face_polygons(half: np.ndarray) -> np.ndarray:
    """The six faces of origin-centred boxes as quads.

    Args:
        half: (N, 3) half-extents.

    Returns:
        (N, 6, 4, 3) vertices; face 2k + j has outward normal (+1, -1)[j] times axis k.
    """
    n = half.shape[0]
    quads = np.zeros((n, 6, 4, 3))
    signs_ab = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], np.float64)
    for k in range(3):
        a, b = (k + 1) % 3, (k + 2) % 3
        for j, sign in enumerate((1.0, -1.0)):
            f = 2 * k + j
            quads[:, f, :, k] = sign * half[:, k, None]
            quads[:, f, :, a] = signs_ab[None, :, 0] * half[:, a, None]
            quads[:, f, :, b] = signs_ab[None, :, 1] * half[:, b, None]
    return quads


def _clip_polygons(poly: np.ndarray, axis: int, sign: float, bound: np.ndarray) -> np.ndarray:
    """Clip convex polygons to the half-space ``sign * x[axis] <= bound`` (Sutherland-Hodgman).

    Polygons are fixed-size vertex arrays; shorter ones repeat their last vertex, which leaves
    both the clipping and the area unchanged. Only the polygons the plane cuts are processed.

    Args:
        poly: (M, V, 3) vertices in cyclic order.
        axis: 0, 1 or 2.
        sign: +1 or -1.
        bound: (M,) the half-space's offset.

    Returns:
        (M, V + 1, 3) clipped polygons (all vertices equal, area 0, when nothing is left).
    """
    m, v, _ = poly.shape
    dist = sign * poly[:, :, axis] - bound[:, None]
    outside = dist > 0
    out = np.empty((m, v + 1, 3))
    out[:, :v] = poly
    out[:, v] = poly[:, -1]
    gone = outside.all(axis=1)
    out[gone] = 0.0
    cut = np.flatnonzero(outside.any(axis=1) & ~gone)
    if cut.size == 0:
        return out
    poly, dist, inside = poly[cut], dist[cut], ~outside[cut]
    mc = cut.size
    nxt = np.roll(poly, -1, axis=1)
    dist_n = np.roll(dist, -1, axis=1)
    crossing = inside != np.roll(inside, -1, axis=1)
    denom = np.where(crossing, dist - dist_n, 1.0)
    t = np.where(crossing, dist / denom, 0.0)
    cand = np.empty((mc, v, 2, 3))
    cand[:, :, 0] = poly
    cand[:, :, 1] = poly + t[:, :, None] * (nxt - poly)
    keep = np.empty((mc, v, 2), bool)
    keep[:, :, 0] = inside
    keep[:, :, 1] = crossing
    cand = cand.reshape(mc, 2 * v, 3)
    keep = keep.reshape(mc, 2 * v)
    # Output slot o takes the o-th kept candidate; slots past the last repeat it.
    # One sorted search over all rows: offset each row's running count past the previous row's.
    rank = np.cumsum(keep, axis=1)
    count = rank[:, -1]
    row = np.arange(mc)[:, None]
    flat = (rank + row * (2 * v + 1)).ravel()
    wanted = np.minimum(np.arange(1, v + 2)[None, :], count[:, None]) + row * (2 * v + 1)
    pick = np.searchsorted(flat, wanted.ravel()).reshape(mc, v + 1) - row * (2 * v)
    out[cut] = np.take_along_axis(cand, pick[:, :, None], axis=1)
    return out


def _polygon_areas(poly: np.ndarray) -> np.ndarray:
    """Areas of planar polygons (M, V, 3) (repeated vertices allowed); returns (M,)."""
    rel = poly - poly[:, :1, :]
    cross = np.cross(rel, np.roll(rel, -1, axis=1)).sum(axis=1)
    return 0.5 * np.linalg.norm(cross, axis=-1)


def _clipped_face_areas(half_own: np.ndarray, rot: np.ndarray, centre: np.ndarray,
                        half_box: np.ndarray, tol: np.ndarray) -> np.ndarray:
    """Areas of the faces of boxes X that lie inside origin-centred axis-aligned boxes Y.

    Args:
        half_own: (N, 3) half-extents of X.
        rot, centre: (N, 3, 3), (N, 3) pose of X in Y's frame.
        half_box: (N, 3) half-extents of Y.
        tol: (N,) how far outside Y a point still counts as inside, m.

    Returns:
        (N, 6) areas, faces ordered as :func:`_face_polygons`.
    """
    n = half_own.shape[0]
    quads = _face_polygons(half_own)
    quads = np.einsum("nij,nfkj->nfki", rot, quads) + centre[:, None, None, :]
    poly = quads.reshape(n * 6, 4, 3)
    bound = np.repeat(half_box + tol[:, None], 6, axis=0)
    for axis in range(3):
        for sign in (1.0, -1.0):
            poly = _clip_polygons(poly, axis, sign, bound[:, axis])
    return _polygon_areas(poly).reshape(n, 6)


def box_intersection_volume(srt_1: np.ndarray, sizes_1: np.ndarray, srt_2: np.ndarray,
                            sizes_2: np.ndarray) -> np.ndarray:
    """Exact volume of the intersection of pairs of oriented boxes.

    The intersection is convex; its boundary is made of the parts of each box's faces that lie
    inside the other box. By the divergence theorem its volume is a third of the sum over those
    face parts of (plane offset from a common origin) x (area). A face of box 2 lying in the plane
    of a same-facing face of box 1 would be counted twice and is left out.

    Args:
        srt_1, srt_2: (N, 4, 4) NOCS -> camera similarities.
        sizes_1, sizes_2: (N, 3) box sizes in NOCS units.

    Returns:
        (N,) intersection volumes, m^3.
    """
    c1, ax1, h1 = oriented_box(srt_1, sizes_1)
    c2, ax2, h2 = oriented_box(srt_2, sizes_2)
    n = c1.shape[0]
    if n == 0:
        return np.zeros(0)
    # Box 2 in box 1's frame (origin at box 1's centre).
    rot = np.einsum("nji,njk->nik", ax1, ax2)
    centre = np.einsum("nji,nj->ni", ax1, c2 - c1)
    scale = np.maximum(h1.max(axis=1), h2.max(axis=1))
    tol = 1e-9 * scale
    # Faces of box 2, clipped by box 1 (box 1's frame).
    area_2 = _clipped_face_areas(h2, rot, centre, h1, 2 * tol)
    # Faces of box 1, clipped by box 2 (box 2's frame).
    rot_t = np.transpose(rot, (0, 2, 1))
    area_1 = _clipped_face_areas(h1, rot_t, -np.einsum("nij,nj->ni", rot_t, centre), h2, 2 * tol)
    # Plane offsets from box 1's centre: face 2k+j has outward normal s_j * axis k.
    signs = np.array([1.0, -1.0])
    offset_1 = np.repeat(h1, 2, axis=1)
    normals_2 = rot[:, :, :, None] * signs  # (N, 3 xyz, 3 axes, 2 signs)
    normals_2 = np.transpose(normals_2, (0, 2, 3, 1)).reshape(n, 6, 3)
    offset_2 = np.einsum("nfi,ni->nf", normals_2, centre) + np.repeat(h2, 2, axis=1)
    # A face of box 2 lying on a same-facing face plane of box 1 is already counted by box 1.
    quads_2 = np.einsum("nij,nfkj->nfki", rot, _face_polygons(h2)) + centre[:, None, None, :]
    coplanar = np.zeros((n, 6), bool)
    for k in range(3):
        for sign in signs:
            on_plane = np.abs(sign * quads_2[:, :, :, k] - h1[:, k, None, None]) <= tol[:, None, None]
            same_side = sign * normals_2[:, :, k] > 0.5
            coplanar |= on_plane.all(axis=2) & same_side
    area_2 = np.where(coplanar, 0.0, area_2)
    volume = ((offset_1 * area_1).sum(axis=1) + (offset_2 * area_2).sum(axis=1)) / 3.0
    return np.clip(volume, 0.0, None)


def exact_iou(srt_1: np.ndarray, sizes_1: np.ndarray, srt_2: np.ndarray, sizes_2: np.ndarray
              ) -> np.ndarray:
    """Exact IoU of pairs of oriented boxes.

    Args:
        srt_1, srt_2: (N, 4, 4) NOCS -> camera similarities.
        sizes_1, sizes_2: (N, 3) NOCS-unit box sizes.

    Returns:
        (N,) intersection volume over union volume.
    """
    srt_1, srt_2 = np.asarray(srt_1, np.float64), np.asarray(srt_2, np.float64)
    sizes_1, sizes_2 = np.asarray(sizes_1, np.float64), np.asarray(sizes_2, np.float64)
    _, _, h1 = oriented_box(srt_1, sizes_1)
    _, _, h2 = oriented_box(srt_2, sizes_2)
    vol1 = 8.0 * np.prod(h1, axis=1)
    vol2 = 8.0 * np.prod(h2, axis=1)
    inter = box_intersection_volume(srt_1, sizes_1, srt_2, sizes_2)
    inter = np.minimum(inter, np.minimum(vol1, vol2))
    return _ratio(inter, vol1 + vol2 - inter)


def _half_axes(srt: np.ndarray, sizes: np.ndarray) -> np.ndarray:
    """(N, 3, 3) half box axes: row k is size_k / 2 times column k of the 3x3 block (metres)."""
    return 0.5 * np.transpose(srt[:, :3, :3], (0, 2, 1)) * sizes[:, :, None]


def _aabb_overlap(c1: np.ndarray, e1: np.ndarray, c2: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """Overlap volume of axis-aligned boxes given by centres (N, 3) and half-extents (N, 3)."""
    lo = np.maximum(c1 - e1, c2 - e2)
    hi = np.minimum(c1 + e1, c2 + e2)
    return np.prod(np.clip(hi - lo, 0.0, None), axis=-1)


def _aabb_iou(c1: np.ndarray, e1: np.ndarray, c2: np.ndarray, e2: np.ndarray) -> np.ndarray:
    inter = _aabb_overlap(c1, e1, c2, e2)
    union = 8.0 * np.prod(e1, axis=-1) + 8.0 * np.prod(e2, axis=-1) - inter
    return _ratio(inter, union)


def iou_3d(mode: str, pred_srt: np.ndarray, pred_sizes: np.ndarray, gt_srt: np.ndarray,
           gt_sizes: np.ndarray, symmetric: np.ndarray, chunk: int = 8192) -> np.ndarray:
    """3D IoU of prediction/ground-truth box pairs, maximised over y rotations for symmetric ones.

    For a symmetric pair the prediction's box is rotated about its own y axis by 2 pi i / 20
    (i = 0..19) and the best IoU is kept, as in the reference.

    Args:
        mode: ``legacy``, ``fixed`` or ``exact``.
        pred_srt, gt_srt: (N, 4, 4) NOCS -> camera similarities.
        pred_sizes, gt_sizes: (N, 3) NOCS-unit box sizes.
        symmetric: (N,) bool, the pair is rotationally symmetric about y.
        chunk: pairs per vectorised batch (bounds memory).

    Returns:
        (N,) float64 IoU in [0, 1].
    """
    if mode not in IOU_MODES:
        raise ValueError(f"unknown IoU mode {mode!r} (known: {', '.join(IOU_MODES)})")
    pred_srt = np.asarray(pred_srt, np.float64).reshape(-1, 4, 4)
    gt_srt = np.asarray(gt_srt, np.float64).reshape(-1, 4, 4)
    pred_sizes = np.asarray(pred_sizes, np.float64).reshape(-1, 3)
    gt_sizes = np.asarray(gt_sizes, np.float64).reshape(-1, 3)
    symmetric = np.asarray(symmetric, bool).reshape(-1)
    n = pred_srt.shape[0]
    out = np.zeros(n)
    for start in range(0, n, chunk):
        sl = slice(start, min(n, start + chunk))
        out[sl] = _iou_chunk(mode, pred_srt[sl], pred_sizes[sl], gt_srt[sl], gt_sizes[sl],
                             symmetric[sl])
    return out


def _rotated_predictions(p_srt: np.ndarray, sym: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each pair's candidate prediction poses and the pair each belongs to.

    Returns:
        (K, 4, 4) ``sRT @ R_y(2 pi i / 20)`` (i = 0 only for asymmetric pairs) and (K,) pairs.
    """
    n = p_srt.shape[0]
    n_rot = np.where(sym, N_SYMMETRY_ROTATIONS, 1)
    pair = np.repeat(np.arange(n), n_rot)
    k = np.arange(pair.size) - np.repeat(np.cumsum(n_rot) - n_rot, n_rot)
    theta = 2.0 * np.pi * k / float(N_SYMMETRY_ROTATIONS)
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    base = p_srt[pair]
    out = base.copy()
    out[:, :3, 0] = c * base[:, :3, 0] - s * base[:, :3, 2]
    out[:, :3, 2] = s * base[:, :3, 0] + c * base[:, :3, 2]
    return out, pair


def _iou_chunk(mode: str, p_srt: np.ndarray, p_size: np.ndarray, g_srt: np.ndarray,
               g_size: np.ndarray, sym: np.ndarray) -> np.ndarray:
    n = p_srt.shape[0]
    p_all, pair = _rotated_predictions(p_srt, sym)
    g_all, ps, gs = g_srt[pair], p_size[pair], g_size[pair]
    hp, hg = _half_axes(p_all, ps), _half_axes(g_all, gs)
    cp, cg = p_all[:, :3, 3], g_all[:, :3, 3]
    if mode == "legacy":
        corners_p = cp[:, None, :] + _CORNER_SIGNS @ hp
        corners_g = cg[:, None, :] + _CORNER_SIGNS @ hg
        values = legacy_iou(corners_p, corners_g)
    elif mode == "fixed":
        values = _aabb_iou(cp, np.abs(hp).sum(axis=1), cg, np.abs(hg).sum(axis=1))
    else:
        values = _exact_max(p_all, ps, g_all, gs, pair, hp, hg, cp, cg)
    best = np.zeros(n)
    np.maximum.at(best, pair, values)
    return best


def _exact_max(p_all: np.ndarray, ps: np.ndarray, g_all: np.ndarray, gs: np.ndarray,
               pair: np.ndarray, hp: np.ndarray, hg: np.ndarray, cp: np.ndarray,
               cg: np.ndarray) -> np.ndarray:
    """Exact IoU of every candidate, computed only where it can beat its pair's best.

    An upper bound of each candidate's intersection is the smallest of the two volumes and the
    overlaps of axis-aligned boxes in the camera frame and in each box's own frame. Candidates are
    visited per pair in decreasing bound; those whose bound cannot beat the best exact value found
    so far are skipped (they keep 0, which leaves the pair's maximum unchanged).
    """
    k = pair.size
    vol_p = 8.0 * np.prod(np.linalg.norm(hp, axis=2), axis=1)
    vol_g = 8.0 * np.prod(np.linalg.norm(hg, axis=2), axis=1)
    bound = np.minimum(vol_p, vol_g)
    bound = np.minimum(bound, _aabb_overlap(cp, np.abs(hp).sum(axis=1), cg, np.abs(hg).sum(axis=1)))
    for own, other, c_own, c_other in ((hg, hp, cg, cp), (hp, hg, cp, cg)):
        # Work in the frame of ``own``: its box is axis-aligned there.
        lengths = np.linalg.norm(own, axis=2)
        axes = own / np.where(lengths > 0, lengths, 1.0)[:, :, None]
        centre = np.einsum("nkj,nj->nk", axes, c_other - c_own)
        extent = np.abs(np.einsum("nkj,nij->nik", axes, other)).sum(axis=1)
        bound = np.minimum(bound, _aabb_overlap(np.zeros_like(centre), lengths, centre, extent))
    iou_bound = _ratio(bound, vol_p + vol_g - bound)
    values = np.zeros(k)
    order = np.lexsort((-iou_bound, pair))
    counts = np.bincount(pair, minlength=int(pair.max()) + 1 if k else 0)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    best = np.zeros(counts.size)
    live = counts > 0
    for r in range(int(counts.max()) if k else 0):
        pairs = np.flatnonzero(live & (counts > r))
        idx = order[starts[pairs] + r]
        useful = iou_bound[idx] > best[pairs]
        live[pairs[~useful]] = False
        pairs, idx = pairs[useful], idx[useful]
        if idx.size == 0:
            break
        values[idx] = exact_iou(p_all[idx], ps[idx], g_all[idx], gs[idx])
        best[pairs] = np.maximum(best[pairs], values[idx])
    return values
