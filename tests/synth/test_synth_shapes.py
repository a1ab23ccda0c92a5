from __future__ import annotations

import numpy as np
import pytest

from spdpose.categories import CATEGORIES
from spdpose.synth.mesh import (
    box,
    is_closed_oriented,
    lathe,
    sample_surface,
    signed_volume,
    superellipsoid,
    tube,
)
from spdpose.synth.shapes import make_shape
from spdpose.synth.variety import chamfer


def _shapes(category: str, n: int = 6):
    return [make_shape(category, np.random.default_rng([5, i]), f"{category}-{i}") for i in range(n)]


def test_primitives_are_closed_and_outward():
    meshes = [
        box(np.array([1.0, 2.0, 3.0])),
        lathe(np.array([(0, 0), (1, 0), (1, 1), (0.5, 1.5), (0, 1.5)])),
        tube(np.array([[0, 0, 0], [1, 0.2, 0], [2, 0, 0.1]]), np.array([0.1, 0.2])),
        superellipsoid(np.array([1.0, 0.5, 0.3]), 3.0, 6),
    ]
    for m in meshes:
        assert is_closed_oriented(m)
        assert signed_volume(m) > 0
    assert signed_volume(meshes[0]) == pytest.approx(6.0)


def test_mirrored_mesh_stays_outward():
    m = box(np.array([1.0, 1.0, 1.0])).transformed(np.diag([-1.0, 1.0, 1.0]))
    assert signed_volume(m) > 0 and is_closed_oriented(m)


@pytest.mark.parametrize("category", CATEGORIES)
def test_family_in_nocs_frame(category):
    for shape in _shapes(category):
        v = shape.mesh.vertices
        assert is_closed_oriented(shape.mesh)
        assert np.abs(v).max() <= 0.5 + 1e-12
        extent = np.ptp(v, axis=0)
        np.testing.assert_allclose(extent, shape.nocs_extent, atol=1e-12)
        assert np.linalg.norm(shape.nocs_extent) == pytest.approx(1.0)
        centre = (v.min(axis=0) + v.max(axis=0)) / 2
        np.testing.assert_allclose(centre, shape.nocs_center, atol=1e-12)
        if category != "mug":
            np.testing.assert_allclose(centre, 0.0, atol=1e-12)


def test_category_conventions():
    for s in _shapes("bottle"):
        assert s.nocs_extent[1] > s.nocs_extent[0]  # tall in y
        assert s.nocs_extent[0] == pytest.approx(s.nocs_extent[2], rel=0.02)  # round in xz
    for s in _shapes("bowl"):
        assert s.nocs_extent[0] > s.nocs_extent[1]  # wide
    # Cans from food tins to slim drink cans (height over diameter 0.75-3.0), around the
    # official prior's mean can (1.7); generator 1.1 drew none slenderer than 1.6, 1.2 none
    # slenderer than 2.25.
    ratios = np.array([s.nocs_extent[1] / s.nocs_extent[0] for s in _shapes("can", 40)])
    assert ratios.min() >= 0.75 - 1e-9 and ratios.max() <= 3.0 + 1e-9
    assert ratios.max() > 2.6 and ratios.min() < 1.0 and 1.5 < np.median(ratios) < 2.2
    for s in _shapes("mug"):
        a, b = s.mesh.parts["handle"]
        handle = s.mesh.vertices[s.mesh.triangles[a:b].ravel()]
        assert handle[:, 0].mean() > 0.15  # handle towards +x
        body = s.mesh.vertices[s.mesh.triangles[: s.mesh.parts["body"][1]].ravel()]
        mid = (body.min(axis=0) + body.max(axis=0)) / 2
        assert abs(mid[0]) < 0.01 and abs(mid[2]) < 0.01  # body axis through the origin
    for s in _shapes("laptop"):
        a, b = s.mesh.parts["screen"]
        screen = s.mesh.vertices[s.mesh.triangles[a:b].ravel()]
        assert screen[:, 0].mean() < -0.1  # screen at -x
        assert s.params["opening_deg"] >= 85
        a, b = s.mesh.parts["base"]
        base = s.mesh.vertices[s.mesh.triangles[a:b].ravel()]
        assert np.ptp(base[:, 2]) > 1.1 * np.ptp(base[:, 0])  # wider (along the hinge) than deep
    for s in _shapes("camera"):
        a, b = s.mesh.parts["lens"]
        lens = s.mesh.vertices[s.mesh.triangles[a:b].ravel()]
        body = s.mesh.vertices[s.mesh.triangles[slice(*s.mesh.parts["body"])].ravel()]
        assert lens[:, 2].max() > body[:, 2].max() + 0.01  # the lens sticks out towards +z
        # round in x-y: the lens's axis is z
        assert np.ptp(lens[:, 0]) == pytest.approx(np.ptp(lens[:, 1]), rel=0.1)


def test_shapes_are_deterministic_and_varied():
    a = make_shape("mug", np.random.default_rng(3), "m")
    b = make_shape("mug", np.random.default_rng(3), "m")
    np.testing.assert_array_equal(a.mesh.vertices, b.mesh.vertices)
    for category in CATEGORIES:
        s = _shapes(category, 4)
        ext = np.array([x.nocs_extent for x in s])
        assert ext.std(axis=0).max() > 0.01, category
        rng = np.random.default_rng(0)
        pts = [sample_surface(x.mesh, 2048, rng) for x in s]
        same = chamfer(pts[0], sample_surface(s[0].mesh, 2048, rng))
        between = max(chamfer(pts[i], pts[j]) for i in range(4) for j in range(i + 1, 4))
        assert between > 1.5 * same, category


def test_surface_sampling_is_uniform_by_area():
    m = box(np.array([2.0, 1.0, 1.0]))  # the two 2x1 faces pairs hold 80 % of the area
    pts = sample_surface(m, 20000, np.random.default_rng(0))
    on_x_faces = np.isclose(np.abs(pts[:, 0]), 1.0)
    assert on_x_faces.mean() == pytest.approx(2 / 10, abs=0.02)
