import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spdpose.evaluation.boxes import (
    IOU_MODES,
    box_corners,
    box_intersection_volume,
    exact_iou,
    iou_3d,
    legacy_iou,
)

from .synthetic import axis_rotation, random_rotation, srt

ONE = np.ones((1, 3))
NO = np.zeros(1, bool)


def iou(mode, a, b, size_a=ONE, size_b=ONE, sym=NO):
    return float(iou_3d(mode, a[None], size_a, b[None], size_b, sym)[0])


@pytest.mark.parametrize("gap", [0.2, 0.4])
def test_two_cubes_apart_document_example(gap):
    # Two 20 cm cubes 1 m in front of the camera, centres `gap` apart (touching / 20 cm gap).
    a = srt(0.2, np.eye(3), [0, 0, 1.0])
    b = srt(0.2, np.eye(3), [gap, 0, 1.0])
    assert iou("legacy", a, b) == pytest.approx(2 / 3)
    assert iou("fixed", a, b) == 0.0
    assert iou("exact", a, b) == pytest.approx(0.0, abs=1e-12)


def test_legacy_by_hand():
    """A 10 cm cube inside a 20 cm one, both centred 1 m in front of the camera (true IoU 1/8).

    The published routine takes, for each corner k, the interval [min, max] of its own three
    coordinates and multiplies the eight lengths. Here max is always z (0.9/1.1 for the big
    cube, 0.95/1.05 for the small one), min is min(x, y): -0.1 (-0.05) at the six corners where
    x or y is negative, +0.1 (+0.05) at the two where both are positive. The intersection of
    corner k runs from the larger min to the smaller max: z high gives max 1.05 (the small
    cube's), z low 0.9 (the big one's). Corner by corner, with z high / low:
      big:          six corners 1.2 / 1.0,   two corners 1.0 / 0.8
      small:        six corners 1.1 / 1.0,   two corners 1.0 / 0.9
      intersection: six corners 1.1 / 0.95,  two corners 0.95 / 0.8
    """
    big = (1.2 * 1.0) ** 3 * (1.0 * 0.8)  # 1.3824
    small = (1.1 * 1.0) ** 3 * (1.0 * 0.9)  # 1.1979
    inter = (1.1 * 0.95) ** 3 * (0.95 * 0.8)  # 0.867286...
    expected = inter / (big + small - inter)
    assert expected == pytest.approx(0.506293, abs=1e-6)
    a = srt(0.2, np.eye(3), [0, 0, 1.0])
    b = srt(0.1, np.eye(3), [0, 0, 1.0])
    assert iou("legacy", a, b) == pytest.approx(expected, rel=1e-12)
    ca = box_corners(np.ones(3)) * 0.2 + [0, 0, 1.0]
    cb = box_corners(np.ones(3)) * 0.1 + [0, 0, 1.0]
    assert legacy_iou(ca[None], cb[None])[0] == pytest.approx(expected, rel=1e-12)
    assert iou("fixed", a, b) == pytest.approx(1 / 8)  # the true overlap, for contrast


def test_half_overlap_axis_aligned_all_modes():
    # 20 cm cubes shifted by 10 cm along x: intersection 1/2 cube, union 3/2 cube.
    a = srt(0.2, np.eye(3), [0, 0, 1.0])
    b = srt(0.2, np.eye(3), [0.1, 0, 1.0])
    assert iou("fixed", a, b) == pytest.approx(1 / 3)
    assert iou("exact", a, b) == pytest.approx(1 / 3)


def test_rotated_cube_fixed_vs_exact():
    # A cube rotated 45 deg about y against itself unrotated: the axis-aligned box of the rotated
    # one is sqrt(2) wider in x and z; the exact intersection is a regular octagonal prism.
    a = srt(0.2, np.eye(3), [0, 0, 1.0])
    b = srt(0.2, axis_rotation([0, 1, 0], np.pi / 4), [0, 0, 1.0])
    assert iou("fixed", a, b) == pytest.approx(1 / 2)
    octagon = 2 * (np.sqrt(2) - 1) * 0.2 ** 2  # area of the octagon inside a 0.2 square
    inter = octagon * 0.2
    assert iou("exact", a, b) == pytest.approx(inter / (2 * 0.2 ** 3 - inter))


def test_contained_box():
    a = srt(0.3, random_rotation(np.random.default_rng(1)), [0.1, 0.0, 1.0])
    big = np.array([[1.0, 1.0, 1.0]])
    small = np.array([[0.5, 0.5, 0.5]])
    assert iou("exact", a, a, small, big) == pytest.approx(1 / 8)


@pytest.mark.parametrize("mode", IOU_MODES)
def test_identical_boxes_are_one(mode):
    rng = np.random.default_rng(3)
    a = srt(0.25, random_rotation(rng), [0.0, 0.1, 0.9])
    size = np.array([[0.3, 0.8, 0.5]])
    assert iou(mode, a, a, size, size) == pytest.approx(1.0)


def test_symmetric_maximisation():
    # A flat box rotated 90 deg about y: asymmetric IoU is low, symmetric finds the match.
    size = np.array([[1.0, 0.4, 0.2]])
    a = srt(0.3, np.eye(3), [0, 0, 1.0])
    b = srt(0.3, axis_rotation([0, 1, 0], np.pi / 2), [0, 0, 1.0])
    for mode in ("fixed", "exact"):
        assert iou(mode, a, b, size, size) < 0.3
        assert iou(mode, a, b, size, size, np.ones(1, bool)) == pytest.approx(1.0)


def _monte_carlo(a, sa, b, sb, n, rng):
    ca = a[:3, 3]
    ra = np.linalg.norm(a[:3, :3], axis=0) * sa / 2
    rb = np.linalg.norm(b[:3, :3], axis=0) * sb / 2
    # Sample box a uniformly; the fraction inside b times vol(a) is the intersection.
    local = rng.uniform(-1, 1, (n, 3)) * ra
    pts = ca + local @ (a[:3, :3] / np.linalg.norm(a[:3, :3], axis=0)).T
    rot_b = b[:3, :3] / np.linalg.norm(b[:3, :3], axis=0)
    in_b = np.all(np.abs((pts - b[:3, 3]) @ rot_b) <= rb, axis=1)
    va, vb = 8 * np.prod(ra), 8 * np.prod(rb)
    inter = in_b.mean() * va
    return inter / (va + vb - inter), inter


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2 ** 31 - 1))
def test_exact_matches_monte_carlo(seed):
    rng = np.random.default_rng(seed)
    sa, sb = rng.uniform(0.3, 1.0, 3), rng.uniform(0.3, 1.0, 3)
    a = srt(rng.uniform(0.15, 0.3), random_rotation(rng), rng.normal(0, 0.04, 3))
    b = srt(rng.uniform(0.15, 0.3), random_rotation(rng), rng.normal(0, 0.04, 3))
    mc, mc_inter = _monte_carlo(a, sa, b, sb, 200_000, rng)
    ex = exact_iou(a[None], sa[None], b[None], sb[None])[0]
    inter = box_intersection_volume(a[None], sa[None], b[None], sb[None])[0]
    va = np.prod(np.linalg.norm(a[:3, :3], axis=0) * sa)
    # Binomial standard error of the fraction inside, as a volume: <= 0.5 / sqrt(n) * va.
    assert inter == pytest.approx(mc_inter, abs=4 * 0.5 / np.sqrt(200_000) * va + 1e-12)
    assert ex == pytest.approx(mc, abs=0.01)


def test_exact_coplanar_faces_counted_once():
    # Same orientation, sharing three faces: intersection is the smaller box.
    a = srt(0.2, np.eye(3), [0, 0, 1.0])
    b = srt(0.2, np.eye(3), [0.05, 0.05, 1.05])
    size_b = np.array([[0.5, 0.5, 0.5]])
    # b spans [0, 0.1] in each axis offset, inside a's [-0.1, 0.1]: faces on a's planes.
    assert box_intersection_volume(a[None], ONE, b[None], size_b)[0] == pytest.approx(0.1 ** 3)


def test_exact_vectorised_equals_single():
    rng = np.random.default_rng(5)
    n = 40
    a = np.array([srt(0.2, random_rotation(rng), rng.normal(0, 0.05, 3)) for _ in range(n)])
    b = np.array([srt(0.2, random_rotation(rng), rng.normal(0, 0.05, 3)) for _ in range(n)])
    s = rng.uniform(0.3, 1.0, (n, 3))
    batch = exact_iou(a, s, b, s)
    single = [exact_iou(a[i:i + 1], s[i:i + 1], b[i:i + 1], s[i:i + 1])[0] for i in range(n)]
    np.testing.assert_allclose(batch, single, atol=1e-12)


def test_empty_input():
    assert iou_3d("exact", np.zeros((0, 4, 4)), np.zeros((0, 3)), np.zeros((0, 4, 4)),
                  np.zeros((0, 3)), np.zeros(0, bool)).shape == (0,)


@pytest.mark.parametrize("mode", ["legacy", "fixed"])
def test_closed_forms_equal_the_corner_form(mode):
    # The published form: 4x4 products sRT @ R_y, corners transformed, extremes of the corners.
    from spdpose.evaluation.boxes import fixed_iou, transform_points, y_rotations

    rng = np.random.default_rng(9)
    n = 30
    a = np.array([srt(0.2, random_rotation(rng), rng.normal(0, 0.05, 3) + [0, 0, 1])
                  for _ in range(n)])
    b = np.array([srt(0.2, random_rotation(rng), rng.normal(0, 0.05, 3) + [0, 0, 1])
                  for _ in range(n)])
    sa, sb = rng.uniform(0.3, 1.0, (n, 3)), rng.uniform(0.3, 1.0, (n, 3))
    form = legacy_iou if mode == "legacy" else fixed_iou
    rots = y_rotations()
    expected = np.max([form(transform_points(a @ r, box_corners(sa)),
                            transform_points(b, box_corners(sb))) for r in rots], axis=0)
    got = iou_3d(mode, a, sa, b, sb, np.ones(n, bool))
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-12)
