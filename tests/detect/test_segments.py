"""The geometric detector's segment arithmetic against independent computations: percentiles
against numpy's, near pairs against a loop over the pairs, the bounding-box shortcut of the gap
test against the distance itself, a board's tilt against the angle it was built at.
"""

import numpy as np

from spdpose.detect.segments import Segment, gap, gap_above, near_pairs, percentiles


def test_percentiles_equal_numpys_to_the_bit():
    rng = np.random.default_rng(3)
    for n in (1, 2, 3, 7, 50, 999, 4000):
        for shape in ((n,), (n, 3)):
            for dtype in (np.float64, np.float32):
                x = (rng.normal(size=shape) * rng.uniform(0.001, 5)).astype(dtype)
                want = np.percentile(x, [2, 98], axis=0)
                got = percentiles(x, (2, 98))
                assert got.dtype == want.dtype
                np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(percentiles(np.array([5.0, 1.0, 3.0]), (0, 50, 100)),
                                  [1.0, 3.0, 5.0])


def test_near_pairs_match_a_loop_over_the_pairs():
    rng = np.random.default_rng(4)
    y1, x1 = rng.integers(0, 200, 30), rng.integers(0, 300, 30)
    boxes = np.stack([y1, x1, y1 + rng.integers(0, 40, 30), x1 + rng.integers(0, 40, 30)], 1)
    r = 15
    want = [(i, j) for i in range(30) for j in range(i + 1, 30)
            if not (boxes[i, 0] - r > boxes[j, 2] or boxes[j, 0] - r > boxes[i, 2]
                    or boxes[i, 1] - r > boxes[j, 3] or boxes[j, 1] - r > boxes[i, 3])]
    assert [tuple(p) for p in near_pairs(boxes, r).tolist()] == want
    assert near_pairs(np.zeros((0, 4), np.int64), r).shape == (0, 2)


def _segment(points: np.ndarray) -> Segment:
    n = len(points)
    return Segment(np.arange(n), (1, n), points, points[:, 1], points[:, [0, 2]])


def test_gap_above_agrees_with_the_gap():
    rng = np.random.default_rng(5)
    for _ in range(40):
        a = _segment(rng.normal(size=(int(rng.integers(3, 900)), 3)) * 0.02)
        b = _segment(rng.normal(size=(int(rng.integers(3, 900)), 3)) * 0.02
                     + rng.uniform(-0.15, 0.15, 3))
        for d in (0.01, 0.04, 0.08):
            assert gap_above(a, b, d) == (gap(a, b) >= d)


def test_tilt_cos_is_the_cosine_of_a_boards_tilt():
    # A 30 x 20 cm board 4 mm thick, its thin axis tilted by a known angle from the table's
    # normal (y in the table frame: _segment's heights are y, its footprint x and z).
    rng = np.random.default_rng(2)
    flat = rng.uniform(-0.5, 0.5, (3000, 3)) * np.array([0.3, 0.004, 0.2])
    for deg in (0.0, 30.0, 60.0, 90.0):
        a = np.radians(deg)
        tilt = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)],
                         [0.0, np.sin(a), np.cos(a)]])
        seg = _segment(flat @ tilt.T + np.array([0.0, 0.2, 0.0]))
        assert abs(seg.tilt_cos - abs(np.cos(a))) < 0.01
