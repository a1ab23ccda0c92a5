"""Footprints on the table: touching objects parted, single objects kept whole."""

from __future__ import annotations

import numpy as np

from spdpose.detect.footprint import FootprintSettings, circle_through, footprint_parts


def ring(rng, centre, radius, n=800, width=0.01, from_deg=0.0, to_deg=360.0):
    """(n, 2) points of a rim seen from above: a band ``width`` wide inside ``radius``, m."""
    a = np.radians(rng.uniform(from_deg, to_deg, n))
    r = rng.uniform(radius - width, radius, n)
    return np.c_[centre[0] + r * np.cos(a), centre[1] + r * np.sin(a)]


def purity(labels, sizes):
    """Per true object (consecutive blocks of ``sizes`` points), the share of its points in
    its most common label, and the number of distinct majority labels."""
    out, majors, start = [], set(), 0
    for n in sizes:
        counts = np.bincount(labels[start:start + n])
        out.append(counts.max() / n)
        majors.add(int(counts.argmax()))
        start += n
    return out, len(majors)


def test_touching_rings_part_where_they_touch():
    # Two bowls and a mug in a row, each touching the next (closed rims: filled cores).
    rng = np.random.default_rng(0)
    parts = [ring(rng, (0.0, 0.0), 0.075), ring(rng, (0.15, 0.0), 0.07),
             ring(rng, (0.26, 0.0), 0.04)]
    labels = footprint_parts(np.concatenate(parts))
    share, distinct = purity(labels, [len(p) for p in parts])
    assert distinct == 3
    assert min(share) >= 0.95


def test_open_rims_part_by_their_circles():
    # Rims whose backs are lost (a ledge, a depth hole): 240 degree arcs touching.
    rng = np.random.default_rng(1)
    parts = [ring(rng, (0.0, 0.0), 0.07, 400, 0.008, 60, 300),
             ring(rng, (0.135, 0.0), 0.065, 400, 0.008, -120, 120)]
    labels = footprint_parts(np.concatenate(parts))
    share, distinct = purity(labels, [len(p) for p in parts])
    assert distinct == 2
    assert min(share) >= 0.9


def test_single_objects_stay_whole():
    rng = np.random.default_rng(2)
    keyboard = rng.uniform([0.0, 0.0], [0.35, 0.22], (3000, 2))
    mug = np.concatenate([ring(rng, (0.0, 0.0), 0.045),
                          ring(rng, (0.062, 0.0), 0.02, 200, 0.006)])  # body and handle
    can = ring(rng, (0.0, 0.0), 0.033, 300, 0.004, 200, 340)  # the front of a can
    for points in (keyboard, mug, can):
        assert footprint_parts(points).max() == 0


def test_no_split_without_cores():
    # With cores deeper than any object, nothing is ever parted.
    rng = np.random.default_rng(0)
    pts = np.concatenate([ring(rng, (0.0, 0.0), 0.075), ring(rng, (0.15, 0.0), 0.07)])
    assert footprint_parts(pts, FootprintSettings(min_core_m=1.0)).max() == 0


def test_circle_through_three_points():
    a, b, c = np.array([[1.0, 0.0]]), np.array([[0.0, 1.0]]), np.array([[-1.0, 0.0]])
    centre, radius = circle_through(a + 2.0, b + 2.0, c + 2.0)
    np.testing.assert_allclose(centre, [[2.0, 2.0]], atol=1e-12)
    np.testing.assert_allclose(radius, [1.0], atol=1e-12)
    _, flat = circle_through(a, np.array([[0.0, 0.0]]), c)  # collinear
    assert np.isinf(flat[0])
