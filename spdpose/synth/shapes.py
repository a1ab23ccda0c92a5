"""Procedural shape families of the six categories, in the NOCS canonical frame.

Every family draws its proportions from the random generator it is given, builds the model from
closed primitives (surfaces of revolution, swept tubes, boxes) in arbitrary units, and maps it to
NOCS (docs/reference.md, "Canonical frame (NOCS)"): +y up, tight box diagonal 1, box-centred,
symmetric categories about y, mug handle towards +x with the body's axis through the origin,
laptop screen at -x with the hinge along z, camera lens along +z.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.errors import InputError
from spdpose.synth.mesh import (
    Mesh,
    box,
    lathe,
    merge,
    normalize_nocs,
    rounded_box,
    superellipsoid,
    tube,
)


@dataclass(frozen=True)
class Shape:
    """One generated model.

    Attributes:
        category: one of :data:`spdpose.categories.CATEGORIES`.
        model_id: the model's name (no spaces).
        mesh: the model in NOCS units (all coordinates within [-0.5, 0.5]).
        nocs_extent: (3,) tight box extents in NOCS units; its norm is 1.
        nocs_center: (3,) centre of the tight box in NOCS coordinates (zero except for mugs,
            whose origin is the body's axis).
        params: the family's drawn parameters (plain floats), for the record.
    """

    category: str
    model_id: str
    mesh: Mesh
    nocs_extent: np.ndarray
    nocs_center: np.ndarray
    params: dict[str, float] = field(default_factory=dict)


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _bottle(rng: np.random.Generator, seg: int) -> tuple[Mesh, dict[str, float]]:
    h = 1.0
    rb = _u(rng, 0.11, 0.24)
    rn = max(0.035, rb * _u(rng, 0.22, 0.55))
    neck_len = _u(rng, 0.06, 0.22)
    cap_h = _u(rng, 0.03, 0.09)
    ys = _u(rng, 0.4, min(0.75, h - cap_h - neck_len - 0.1))
    rc = rn * _u(rng, 1.0, 1.25)
    q = _u(rng, 0.5, 2.5)
    waist = _u(rng, -0.12, 0.08) if rng.random() < 0.5 else 0.0
    y_neck = h - cap_h - neck_len
    base_r = rb * _u(rng, 0.8, 0.95)
    punt = _u(rng, 0.005, 0.03)  # concave base
    pts = [(0.0, punt), (base_r, 0.0), (rb, 0.04 * rb / 0.2)]
    for t in np.linspace(0.15, 0.85, 5):  # body, optionally waisted
        y = 0.04 + t * (ys - 0.04)
        pts.append((rb * (1.0 + waist * np.sin(np.pi * t)), y))
    pts.append((rb, ys))
    for t in np.linspace(0.0, 1.0, 10)[1:]:
        r = rn + (rb - rn) * (0.5 + 0.5 * np.cos(np.pi * t)) ** q
        pts.append((r, ys + t * (y_neck - ys)))
    pts += [(rn, h - cap_h), (rc, h - cap_h), (rc, h), (0.0, h)]
    params = {"body_radius": rb, "shoulder": ys, "neck_radius": rn, "neck_length": neck_len,
              "cap_height": cap_h, "shoulder_power": q, "waist": waist}
    return lathe(np.array(pts), seg), params


def _bowl(rng: np.random.Generator, seg: int) -> tuple[Mesh, dict[str, float]]:
    rim = 1.0
    h = _u(rng, 0.45, 0.95)
    r_foot = _u(rng, 0.28, 0.55)
    foot_h = _u(rng, 0.0, 0.06)
    t = _u(rng, 0.025, 0.06)
    p = _u(rng, 0.35, 0.9)
    flare = _u(rng, 0.0, 0.12)

    def outer(y: np.ndarray) -> np.ndarray:
        s = np.clip((y - foot_h) / (h - foot_h), 0.0, 1.0)
        return r_foot + (rim - r_foot) * (s**p * (1 - flare) + flare * s**3)

    ys = np.linspace(foot_h, h, 14)
    pts = [(0.0, min(0.01, 0.3 * (foot_h + t))), (r_foot * 0.97, 0.0)]
    if foot_h > 0.005:
        pts.append((r_foot, foot_h))
    pts += [(float(outer(y)), float(y)) for y in ys[1:]]
    pts.append((rim - t * 0.5, h + t * 0.25))
    y_in = foot_h + t
    for y in ys[::-1]:
        if y <= y_in + 1e-6:
            break
        pts.append((max(0.02, float(outer(y)) - t), float(y)))
    pts.append((max(0.02, r_foot - t), y_in))
    pts.append((0.0, y_in - 0.3 * t))  # the inside bottom dips slightly at the centre
    params = {"height": h, "foot_radius": r_foot, "foot_height": foot_h, "wall": t,
              "power": p, "flare": flare}
    return lathe(np.array(pts), seg), params


def _can(rng: np.random.Generator, seg: int) -> tuple[Mesh, dict[str, float]]:
    r = 1.0
    # Height over diameter 0.75-3.0: from food tins to slim and tall drink cans (a 250 ml slim
    # can is 2.5, REAL275's Lotte Milkis and Arizona tea cans 2.5-2.9); the official prior's
    # mean can is 1.7 (benchmarks/shape_gap.py). Squat cans only taught the classifier that a
    # slender can is a bottle; a can differs from a bottle by its missing neck, not its aspect.
    h = r * _u(rng, 1.5, 6.0)
    ch_b = _u(rng, 0.04, 0.2)
    ch_t = _u(rng, 0.03, 0.25)
    lid = _u(rng, 0.02, 0.08)
    top_r = r * (1.0 - 0.7 * ch_t)
    pts = [(0.0, 0.08 * ch_b + 0.01), (r * (1 - ch_b), 0.0), (r, ch_b * 0.6), (r, h - ch_t),
           (top_r, h), (top_r - 0.04, h), (top_r - 0.07, h - lid), (0.0, h - 0.6 * lid)]
    params = {"height": h, "bottom_chamfer": ch_b, "top_taper": ch_t, "lid_depth": lid}
    return lathe(np.array(pts), seg), params


def _mug(rng: np.random.Generator, seg: int) -> tuple[Mesh, dict[str, float]]:
    rb = 1.0
    h = _u(rng, 1.4, 2.8)
    taper = _u(rng, -0.12, 0.2)
    bulge = _u(rng, -0.05, 0.1) if rng.random() < 0.4 else 0.0
    t = _u(rng, 0.05, 0.1)
    bottom = _u(rng, 0.06, 0.15)

    def radius(y: np.ndarray | float) -> np.ndarray:
        s = np.asarray(y) / h
        return rb * (1.0 + taper * s + bulge * np.sin(np.pi * s))

    ys = np.linspace(0.05, h, 10)
    pts = [(0.0, 0.02), (rb * 0.95, 0.0)] + [(float(radius(y)), float(y)) for y in ys]
    pts.append((float(radius(h)) - t * 0.5, h + t * 0.2))
    for y in ys[::-1]:
        if y <= bottom + 1e-6:
            break
        pts.append((float(radius(y)) - t, float(y)))
    pts += [(float(radius(bottom)) - t, bottom), (0.0, bottom - 0.015)]
    body = lathe(np.array(pts), seg)

    # Handle: a C/D-shaped tube in the xy plane at +x, its ends buried in the wall.
    y_top = h * _u(rng, 0.72, 0.9)
    y_bot = h * _u(rng, 0.12, 0.35)
    reach = _u(rng, 0.45, 0.9)
    power = _u(rng, 0.5, 1.0)
    th = np.linspace(-np.pi / 2, np.pi / 2, 24)
    ym = (y_top + y_bot) / 2.0
    half = (y_top - y_bot) / 2.0
    y = ym + half * np.sin(th)
    x = radius(y) - t * 0.5 + reach * np.abs(np.cos(th)) ** power
    path = np.stack([x, y, np.zeros_like(x)], axis=1)
    width = _u(rng, 0.1, 0.18)
    thick = _u(rng, 0.06, min(0.11, 0.9 * t + 0.04))
    handle = tube(path, np.array([width, thick]), 14, up=np.array([0.0, 0.0, 1.0]))
    params = {"height": h, "taper": taper, "bulge": bulge, "wall": t, "handle_top": y_top,
              "handle_bottom": y_bot, "handle_reach": reach, "handle_power": power,
              "handle_width": width, "handle_thickness": thick}
    return merge([body, handle], ["body", "handle"]), params


def _laptop(rng: np.random.Generator, seg: int) -> tuple[Mesh, dict[str, float]]:
    # The hinge runs along z, so the laptop's width is its z extent and its depth (front to
    # back) its x extent; real laptops are wider than deep (the official prior: z > x).
    width = 1.0
    d = _u(rng, 0.6, 0.85)  # depth over width
    tb = _u(rng, 0.02, 0.05)
    ts = _u(rng, 0.01, 0.03)
    ls = d * _u(rng, 0.85, 1.0)
    lean = np.radians(_u(rng, -5.0, 45.0))  # opening angle = 90 deg + lean
    wedge = _u(rng, 0.15, 0.5)  # the base thins towards the front (+x)
    w = d  # the base's x extent
    base = box(np.array([w, tb, width]), np.array([0.0, tb / 2.0, 0.0]))
    bv = base.vertices.copy()
    bv[(bv[:, 0] > 0) & (bv[:, 1] > tb / 2.0), 1] = tb * (1.0 - wedge)
    base = Mesh(bv, base.triangles, base.flat)
    up = np.array([-np.sin(lean), np.cos(lean), 0.0])
    normal = np.array([np.cos(lean), np.sin(lean), 0.0])
    hinge = np.array([-w / 2.0 + ts, tb, 0.0])
    centre = hinge + up * (ls / 2.0) - normal * (ts / 2.0)
    rot = np.stack([normal, up, [0.0, 0.0, 1.0]], axis=1)
    screen = box(np.array([ts, ls, width * _u(rng, 0.96, 1.0)])).transformed(rot, centre)
    params = {"depth": d, "base_thickness": tb, "wedge": wedge, "screen_thickness": ts,
              "screen_length": ls,
              "opening_deg": 90.0 + float(np.degrees(lean))}
    return _warp(merge([base, screen], ["base", "screen"]), rng, 0.004), params


def _camera(rng: np.random.Generator, seg: int) -> tuple[Mesh, dict[str, float]]:
    w = 1.0
    h = _u(rng, 0.5, 0.8)
    d = _u(rng, 0.25, 0.5)
    roundness = _u(rng, 2.6, 4.0)
    body = superellipsoid(np.array([w, h, d]), roundness, 10)
    rl = min(_u(rng, 0.16, 0.32), 0.45 * h)
    length = _u(rng, 0.12, 0.55)
    lx = _u(rng, -0.12, 0.12)
    ly = _u(rng, -0.1, 0.05) * h
    steps = int(rng.integers(1, 4))
    prof = [(0.0, 0.0), (rl * 1.08, 0.0)]
    for k in range(steps):
        y0 = length * k / steps
        rk = rl * (1.0 - 0.06 * k) * _u(rng, 0.95, 1.05)
        prof += [(rk, y0 + 0.01), (rk, y0 + length / steps)]
    dome = _u(rng, 0.01, 0.04)
    prof += [(rl * 0.8, length + 0.005), (rl * 0.8, length - 0.03),
             (rl * 0.4, length - 0.03 + 0.75 * dome), (0.0, length - 0.03 + dome)]
    lens_rot = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # y -> z
    lens = lathe(np.array(prof), seg).transformed(lens_rot, np.array([lx, ly, d / 2.0 - 0.02]))
    parts, names = [body, lens], ["body", "lens"]
    grip = rng.random() < 0.6
    if grip:
        side = 1.0 if rng.random() < 0.5 else -1.0
        gw = _u(rng, 0.14, 0.24)
        gd = _u(rng, 0.1, 0.25)
        g = rounded_box(np.array([gw, h * 0.96, d + gd]), 0.05, 24)
        parts.append(g.transformed(np.eye(3), np.array([side * (w / 2 - gw / 2), -0.02 * h,
                                                        gd / 2.0])))
        names.append("grip")
    hump = rng.random() < 0.6
    if hump:
        hw, hh = _u(rng, 0.22, 0.4), _u(rng, 0.1, 0.25) * h
        parts.append(box(np.array([hw, hh + 0.02, d * 0.8]), np.array([lx, h / 2 + hh / 2 - 0.01,
                                                                       -0.02])))
        names.append("viewfinder")
    if rng.random() < 0.7:
        br = _u(rng, 0.03, 0.06)
        button = lathe(np.array([(0.0, 0.0), (br, 0.0), (br, 0.05), (0.0, 0.05)]), 12)
        parts.append(button.transformed(np.eye(3), np.array([_u(rng, 0.2, 0.4) * w,
                                                              h / 2 - 0.01, 0.0])))
        names.append("button")
    params = {"height": h, "depth": d, "roundness": roundness, "lens_radius": rl,
              "lens_length": length,
              "grip": float(grip), "viewfinder": float(hump)}
    return _warp(merge(parts, names), rng, 0.004), params


def _warp(mesh: Mesh, rng: np.random.Generator, amplitude: float) -> Mesh:
    """Displace the vertices by a smooth random field (three plane waves, wavelength about the
    model's size): flat faces tilt and bend slightly, so no large face keeps one constant NOCS
    coordinate (which would bias the 8-bit NOCS map the same way over the whole face).
    """
    size = float(np.ptp(mesh.vertices, axis=0).max())
    v = mesh.vertices.copy()
    for _ in range(3):
        k = rng.normal(size=3)
        k *= 2 * np.pi / (size * rng.uniform(0.8, 1.6) * np.linalg.norm(k))
        e = rng.normal(size=3)
        e /= np.linalg.norm(e)
        v += amplitude * size * e * np.sin(v @ k + rng.uniform(0, 2 * np.pi))[:, None]
    return Mesh(v, mesh.triangles, mesh.flat, dict(mesh.parts))


_FAMILIES: dict[str, Callable[[np.random.Generator, int], tuple[Mesh, dict[str, float]]]] = {
    "bottle": _bottle,
    "bowl": _bowl,
    "camera": _camera,
    "can": _can,
    "laptop": _laptop,
    "mug": _mug,
}


def make_shape(category: str, rng: np.random.Generator, model_id: str, segments: int = 48
               ) -> Shape:
    """Draw one model of a category.

    Args:
        category: one of ``CATEGORIES``.
        rng: the random generator the proportions are drawn from.
        model_id: the name to give the model.
        segments: vertices per ring of surfaces of revolution (detail level).

    Returns:
        A :class:`Shape` in NOCS units.
    """
    if category not in _FAMILIES:
        raise InputError(None, f"unknown category {category!r} (known: {', '.join(CATEGORIES)})")
    raw, params = _FAMILIES[category](rng, segments)
    if category == "mug":
        mesh, extent, centre = normalize_nocs(raw, center_x=0.0, center_z=0.0)
        if np.abs(mesh.vertices).max() > 0.5:  # a very long handle: fall back to box-centring
            mesh, extent, centre = normalize_nocs(raw)
    else:
        mesh, extent, centre = normalize_nocs(raw)
    return Shape(category, model_id, mesh, extent, centre,
                 {k: round(float(v), 6) for k, v in params.items()})
