"""Triangle meshes for the generator: primitives, surfaces of revolution, swept tubes, sampling.

A :class:`Mesh` is a union of closed, consistently oriented components (every edge is shared by
exactly two triangles that traverse it in opposite directions; faces wind counter-clockwise seen
from outside). Units are whatever the caller builds in; :func:`normalize_nocs` maps a mesh into
the NOCS canonical frame.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Mesh:
    """An indexed triangle mesh.

    Attributes:
        vertices: (V, 3) float64 positions.
        triangles: (F, 3) int32 vertex indices, counter-clockwise seen from outside.
        flat: (F,) bool, True for flat-shaded faces (boxes); False where shading interpolates
            vertex normals (curved surfaces; sharp profile corners carry micro-bevels so that
            area-weighted normals keep the crease).
        parts: named triangle ranges ``name -> (start, stop)`` (e.g. a mug's ``handle``).
    """

    vertices: np.ndarray
    triangles: np.ndarray
    flat: np.ndarray
    parts: dict[str, tuple[int, int]] = field(default_factory=dict)

    @property
    def n_triangles(self) -> int:
        """Number of triangles F."""
        return int(self.triangles.shape[0])

    def transformed(self, rotation: np.ndarray, translation: np.ndarray | None = None,
                    scale: float | np.ndarray = 1.0) -> Mesh:
        """``scale * rotation @ v + translation`` for every vertex (scale may be per axis,
        applied before the rotation). A transform with negative determinant flips the winding
        back so the mesh stays outward-oriented.
        """
        s = np.broadcast_to(np.asarray(scale, np.float64), (3,))
        v = (self.vertices * s) @ np.asarray(rotation, np.float64).T
        if translation is not None:
            v = v + np.asarray(translation, np.float64)
        tri = self.triangles
        if np.prod(s) * np.linalg.det(rotation) < 0:
            tri = tri[:, ::-1].copy()
        return Mesh(v, tri, self.flat, dict(self.parts))


def merge(meshes: list[Mesh], names: list[str] | None = None) -> Mesh:
    """Concatenate meshes into one (the union of their components).

    Args:
        meshes: the parts.
        names: optional part name per mesh, recorded in ``parts``.
    """
    verts, tris, parts = [], [], {}
    v_off = f_off = 0
    for k, m in enumerate(meshes):
        verts.append(m.vertices)
        tris.append(m.triangles + v_off)
        if names is not None and names[k]:
            parts[names[k]] = (f_off, f_off + m.n_triangles)
        v_off += m.vertices.shape[0]
        f_off += m.n_triangles
    flat = np.concatenate([m.flat for m in meshes])
    return Mesh(np.concatenate(verts), np.concatenate(tris).astype(np.int32), flat, parts)


def signed_volume(mesh: Mesh) -> float:
    """Enclosed volume (positive for outward orientation), in cubed mesh units."""
    v = mesh.vertices[mesh.triangles]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def _orient_outward(vertices: np.ndarray, triangles: np.ndarray, flat: bool) -> Mesh:
    flags = np.full(triangles.shape[0], flat)
    mesh = Mesh(vertices, triangles.astype(np.int32), flags)
    if signed_volume(mesh) < 0:
        mesh = Mesh(vertices, triangles[:, ::-1].astype(np.int32).copy(), flags)
    return mesh


def is_closed_oriented(mesh: Mesh) -> bool:
    """True when every directed edge appears exactly once and its reverse exactly once."""
    t = mesh.triangles.astype(np.int64)
    n = int(mesh.vertices.shape[0])
    directed = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    codes = directed[:, 0] * n + directed[:, 1]
    uniq, counts = np.unique(codes, return_counts=True)
    if (counts != 1).any():
        return False
    reverse = directed[:, 1] * n + directed[:, 0]
    return bool(np.isin(reverse, uniq, assume_unique=False).all())


def bevel_profile(profile: np.ndarray, corner_deg: float = 35.0, eps: float = 1e-3) -> np.ndarray:
    """Split sharp interior corners of a 2-D profile into two points ``eps`` apart.

    With area-weighted vertex normals, the tiny bevel face barely contributes, so smooth
    shading keeps the crease. Args: profile (M, 2) ``(r, y)``; corner_deg: turning angle above
    which a corner counts as sharp; eps: bevel length relative to the profile's extent.
    """
    p = np.asarray(profile, np.float64)
    scale = float(np.ptp(p, axis=0).max()) * eps
    out = [p[0]]
    for i in range(1, len(p) - 1):
        a, b = p[i] - p[i - 1], p[i + 1] - p[i]
        na, nb = np.linalg.norm(a), np.linalg.norm(b)
        if na < 1e-12 or nb < 1e-12:
            continue
        cos = float(np.dot(a, b) / (na * nb))
        if cos < np.cos(np.radians(corner_deg)) and p[i, 0] > 0:
            da, db = min(scale, 0.3 * na), min(scale, 0.3 * nb)
            out.append(p[i] - a / na * da)
            out.append(p[i] + b / nb * db)
        else:
            out.append(p[i])
    out.append(p[-1])
    return np.array(out)


def lathe(profile: np.ndarray, segments: int = 48, bevel: bool = True) -> Mesh:
    """Closed surface of revolution about the y axis.

    Args:
        profile: (M, 2) points ``(r, y)``, M >= 3; the first and last must lie on the axis
            (r = 0) and all others off it (r > 0). The traced curve, closed by the axis, must not
            cross itself.
        segments: vertices per ring.
        bevel: add micro-bevels at sharp corners (see :func:`bevel_profile`).

    Returns:
        An outward-oriented, closed, smooth-shaded mesh with two poles.
    """
    p = np.asarray(profile, np.float64)
    if bevel:
        p = bevel_profile(p)
    if p.shape[0] < 3 or p[0, 0] != 0 or p[-1, 0] != 0 or (p[1:-1, 0] <= 0).any():
        raise ValueError("lathe profile must start and end on the axis and stay off it between")
    rings = p[1:-1]
    m = rings.shape[0]
    theta = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    c, s = np.cos(theta), np.sin(theta)
    ring_v = np.stack(
        [rings[:, :1] * c[None], np.repeat(rings[:, 1:2], segments, axis=1), rings[:, :1] * s[None]],
        axis=2,
    ).reshape(-1, 3)
    verts = np.concatenate([[[0.0, p[0, 1], 0.0]], ring_v, [[0.0, p[-1, 1], 0.0]]])
    k = np.arange(segments)
    k1 = (k + 1) % segments
    bottom = np.stack([np.zeros(segments, np.int64), 1 + k1, 1 + k], axis=1)
    top_pole = 1 + m * segments
    last = 1 + (m - 1) * segments
    top = np.stack([np.full(segments, top_pole), last + k, last + k1], axis=1)
    quads = []
    for i in range(m - 1):
        a, b = 1 + i * segments, 1 + (i + 1) * segments
        quads.append(np.stack([a + k, a + k1, b + k1], axis=1))
        quads.append(np.stack([a + k, b + k1, b + k], axis=1))
    tris = np.concatenate([bottom, *quads, top])
    return _orient_outward(verts, tris, False)


def box(size: np.ndarray, center: np.ndarray | None = None) -> Mesh:
    """Axis-aligned closed box, flat-shaded. Args: size (3,) full extents; center (3,)."""
    h = np.asarray(size, np.float64) / 2.0
    corners = np.array(
        [[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float64
    ) * h
    if center is not None:
        corners = corners + np.asarray(center, np.float64)
    # Index = 4*ix + 2*iy + iz with i in {0: -, 1: +}.
    faces = np.array(
        [
            [0, 1, 3], [0, 3, 2],  # -x
            [4, 6, 7], [4, 7, 5],  # +x
            [0, 4, 5], [0, 5, 1],  # -y
            [2, 3, 7], [2, 7, 6],  # +y
            [0, 2, 6], [0, 6, 4],  # -z
            [1, 5, 7], [1, 7, 3],  # +z
        ]
    )
    return _orient_outward(corners, faces, True)


def rounded_box(size: np.ndarray, radius: float, segments: int = 24) -> Mesh:
    """A box with rounded vertical edges (a superellipse-like prism about y), smooth-shaded.

    Args:
        size: (3,) full extents; radius: corner radius in the xz plane (clipped to fit);
        segments: vertices per ring (rounded up to a multiple of 4).
    """
    sx, sy, sz = (float(v) / 2.0 for v in size)
    r = min(radius, 0.95 * sx, 0.95 * sz)
    n = max(4, segments // 4) * 4
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False) + np.pi / n
    cx = np.sign(np.cos(t)) * (sx - r)
    cz = np.sign(np.sin(t)) * (sz - r)
    ring = np.stack([cx + r * np.cos(t), cz + r * np.sin(t)], axis=1)
    return _prism(ring, -sy, sy)


@functools.lru_cache(maxsize=8)
def _cube_lattice(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Surface lattice of the cube [-1, 1]^3 with n cells per edge: (V, 3) points and (F, 3)
    outward triangles (a pure function of n, cached).
    """
    index: dict[tuple[int, int, int], int] = {}
    verts: list[tuple[int, int, int]] = []
    tris: list[tuple[int, int, int]] = []
    for a in range(3):
        for side in (0, n):
            b, c = (a + 1) % 3, (a + 2) % 3
            if side == 0:
                b, c = c, b
            for i in range(n):
                for j in range(n):
                    corners = []
                    for di, dj in ((0, 0), (1, 0), (1, 1), (0, 1)):
                        key = [0, 0, 0]
                        key[a], key[b], key[c] = side, i + di, j + dj
                        k = (key[0], key[1], key[2])
                        if k not in index:
                            index[k] = len(verts)
                            verts.append(k)
                        corners.append(index[k])
                    tris.append((corners[0], corners[1], corners[2]))
                    tris.append((corners[0], corners[2], corners[3]))
    q = np.array(verts, np.float64) / n * 2.0 - 1.0
    q.setflags(write=False)
    t = np.array(tris, np.int64)
    t.setflags(write=False)
    return q, t


def superellipsoid(size: np.ndarray, exponent: float, subdivisions: int = 8) -> Mesh:
    """A rounded box ``|x/a|^p + |y/b|^p + |z/c|^p = 1``, smooth-shaded.

    Built from a subdivided cube projected onto the surface, so every face is gently curved
    (exponent 3: the face centres bulge about 4 % of the half-size).

    Args:
        size: (3,) full extents; exponent: p > 2 (larger is boxier);
        subdivisions: grid cells per cube edge.
    """
    q, tris = _cube_lattice(int(subdivisions))
    r = (np.abs(q) ** exponent).sum(axis=1) ** (1.0 / exponent)
    v = q / r[:, None] * (np.asarray(size, np.float64) / 2.0)
    return _orient_outward(v, tris.copy(), False)


def _prism(ring: np.ndarray, y0: float, y1: float) -> Mesh:
    """Closed prism of a convex (x, z) ring between heights y0 < y1, with micro-bevelled caps."""
    n = ring.shape[0]
    height = y1 - y0
    e = 1e-3 * max(height, float(np.ptp(ring, axis=0).max()))
    centre = ring.mean(axis=0)
    inset = centre + (ring - centre) * (1.0 - e / max(1e-9, float(np.ptp(ring, axis=0).max())))
    layers = [(inset, y0), (ring, y0 + e), (ring, y1 - e), (inset, y1)]
    verts = [[centre[0], y0, centre[1]]]
    for rr, y in layers:
        verts.extend([[x, y, z] for x, z in rr])
    verts.append([centre[0], y1, centre[1]])
    verts = np.array(verts)
    k = np.arange(n)
    k1 = (k + 1) % n
    tris = [np.stack([np.zeros(n, np.int64), 1 + k, 1 + k1], axis=1)]
    for i in range(len(layers) - 1):
        a, b = 1 + i * n, 1 + (i + 1) * n
        tris.append(np.stack([a + k, b + k1, a + k1], axis=1))
        tris.append(np.stack([a + k, b + k, b + k1], axis=1))
    top = 1 + len(layers) * n
    last = 1 + (len(layers) - 1) * n
    tris.append(np.stack([np.full(n, top), last + k1, last + k], axis=1))
    return _orient_outward(verts, np.concatenate(tris), False)


def tube(path: np.ndarray, radii: np.ndarray, segments: int = 16, up: np.ndarray | None = None
         ) -> Mesh:
    """A closed tube swept along a polyline, with an elliptical cross-section and flat caps.

    Args:
        path: (P, 3) centre-line points, P >= 2.
        radii: (2,) semi-axes of the cross-section: along the frame's normal (in the plane
            spanned by the path and ``up``) and along the binormal.
        segments: vertices per cross-section.
        up: (3,) a direction not parallel to the path, used to build the frames; default +y.
    """
    path = np.asarray(path, np.float64)
    up = np.array([0.0, 1.0, 0.0]) if up is None else np.asarray(up, np.float64)
    tangent = np.gradient(path, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    binormal = np.cross(tangent, up)
    bad = np.linalg.norm(binormal, axis=1) < 1e-6
    binormal[bad] = np.cross(tangent[bad], [1.0, 0.0, 0.0])
    binormal /= np.linalg.norm(binormal, axis=1, keepdims=True)
    normal = np.cross(binormal, tangent)
    theta = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    a, b = float(radii[0]), float(radii[1])
    offs = (a * np.cos(theta))[None, :, None] * normal[:, None, :] + (
        b * np.sin(theta)
    )[None, :, None] * binormal[:, None, :]
    rings = path[:, None, :] + offs
    n_p = path.shape[0]
    # Micro-bevelled caps: a slightly shrunk ring just inside each end keeps the cap crease.
    e = 0.02
    start_in = path[0] + (1 - e) * offs[0]
    end_in = path[-1] + (1 - e) * offs[-1]
    all_rings = np.concatenate([start_in[None], rings, end_in[None]])
    verts = np.concatenate([path[:1], all_rings.reshape(-1, 3), path[-1:]])
    k = np.arange(segments)
    k1 = (k + 1) % segments
    tris = [np.stack([np.zeros(segments, np.int64), 1 + k1, 1 + k], axis=1)]
    n_r = n_p + 2
    for i in range(n_r - 1):
        r0, r1 = 1 + i * segments, 1 + (i + 1) * segments
        tris.append(np.stack([r0 + k, r0 + k1, r1 + k1], axis=1))
        tris.append(np.stack([r0 + k, r1 + k1, r1 + k], axis=1))
    top = 1 + n_r * segments
    last = 1 + (n_r - 1) * segments
    tris.append(np.stack([np.full(segments, top), last + k, last + k1], axis=1))
    return _orient_outward(verts, np.concatenate(tris), False)


def vertex_normals(mesh: Mesh) -> np.ndarray:
    """(V, 3) float64 unit area-weighted vertex normals."""
    v = mesh.vertices[mesh.triangles]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])  # length = 2 * area
    nv = mesh.vertices.shape[0]
    idx = mesh.triangles.reshape(-1)
    vn = np.stack([np.bincount(idx, np.repeat(fn[:, c], 3), minlength=nv) for c in range(3)],
                  axis=1)
    norm = np.linalg.norm(vn, axis=1, keepdims=True)
    return vn / np.where(norm > 0, norm, 1.0)


def face_areas(mesh: Mesh) -> np.ndarray:
    """(F,) float64 triangle areas."""
    v = mesh.vertices[mesh.triangles]
    return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)


def sample_surface(mesh: Mesh, n: int, rng: np.random.Generator) -> np.ndarray:
    """Points drawn uniformly (by area) on the surface.

    Args:
        mesh: the mesh; n: number of points; rng: the random generator.

    Returns:
        (n, 3) float64 points in mesh units.
    """
    areas = face_areas(mesh)
    cdf = np.cumsum(areas)
    faces = np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right")
    faces = np.minimum(faces, mesh.n_triangles - 1)
    r1, r2 = rng.random(n), rng.random(n)
    s1 = np.sqrt(r1)
    w = np.stack([1.0 - s1, s1 * (1.0 - r2), s1 * r2], axis=1)
    tri = mesh.vertices[mesh.triangles[faces]]
    return np.einsum("nk,nkd->nd", w, tri)


def normalize_nocs(mesh: Mesh, center_x: float | None = None, center_z: float | None = None
                   ) -> tuple[Mesh, np.ndarray, np.ndarray]:
    """Map a mesh into the NOCS canonical frame: tight box diagonal 1, box centred.

    Args:
        mesh: the mesh, already oriented (+y up, category conventions).
        center_x, center_z: use these coordinates (mesh units) as the origin's x / z instead of
            the box centre (the mug convention: the body's axis through the origin).

    Returns:
        (mesh in NOCS units, extent (3,) of its tight box in NOCS units (diagonal 1), centre
        (3,) of that box in NOCS coordinates).
    """
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    extent = hi - lo
    diag = float(np.linalg.norm(extent))
    origin = (lo + hi) / 2.0
    if center_x is not None:
        origin[0] = center_x
    if center_z is not None:
        origin[2] = center_z
    v = (mesh.vertices - origin) / diag
    box_centre = ((lo + hi) / 2.0 - origin) / diag
    return Mesh(v, mesh.triangles, mesh.flat, dict(mesh.parts)), extent / diag, box_centre
