"""The fast RANSAC-Umeyama parts give the answers of the plain ones (issue 8).

Not timed: these check that the closed-form hypothesis fits and the one-product scoring are the
reference's Umeyama SVD and residual test up to rounding, that RANSAC still equals a plain
per-hypothesis loop over the same draws (also on the chunked large-N path and for
ill-conditioned samples), and that fitting a frame's sets in one call gives each set's own
answer.
"""

import numpy as np
import pytest

from spdpose.geometry.align import (
    _fit_hypotheses,
    _inliers,
    _Scorer,
    ransac_umeyama,
    ransac_umeyama_many,
    umeyama,
    umeyama_batch,
    umeyama_batch_fast,
)
from spdpose.geometry.rotations import quaternion_to_matrix


def _rotations(rng, b):
    q = rng.normal(size=(b, 4))
    return np.stack([quaternion_to_matrix(row) for row in q])


def _sets(rng, b=4000):
    """Five-point sets of every kind RANSAC meets: exact, noisy, garbage, mirrored, planar,
    near-collinear, and duplicated samples (drawn with replacement)."""
    src = rng.uniform(-0.5, 0.5, size=(b, 5, 3))
    scale = rng.uniform(0.05, 0.5, b)
    tgt = scale[:, None, None] * np.einsum("bij,bkj->bki", _rotations(rng, b), src)
    tgt += rng.normal(0, 0.5, size=(b, 1, 3)) + [0, 0, 1]
    kind = np.arange(b) % 7
    tgt[kind == 1] += rng.normal(0, 0.01, size=tgt[kind == 1].shape)
    tgt[kind == 2] = rng.normal(size=tgt[kind == 2].shape)
    tgt[kind == 3] *= np.array([-1.0, 1.0, 1.0])
    src[kind == 4, :, 2] = 0.0
    line = rng.normal(size=(b, 1, 3))
    near = src[:, :1] + rng.uniform(-1, 1, size=(b, 5, 1)) * line
    src[kind == 5] = near[kind == 5] + rng.normal(0, 1e-4, size=(np.sum(kind == 5), 5, 3))
    src[kind == 6, 1:3] = src[kind == 6, :1]
    return src, tgt


def test_closed_form_fit_equals_the_svd_umeyama():
    src, tgt = _sets(np.random.default_rng(0))
    s1, r1, t1 = umeyama_batch(src, tgt)
    s2, r2, t2 = umeyama_batch_fast(src, tgt)
    np.testing.assert_allclose(s2, s1, rtol=1e-10)
    np.testing.assert_allclose(r2, r1, atol=1e-9)
    np.testing.assert_allclose(t2, t1, atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(r2), 1.0, atol=1e-12)


def test_closed_form_fit_degenerate_sets():
    same = np.ones((3, 5, 3))
    same[1] = 0.0
    same[2, :, 0] = np.arange(5)  # collinear: rotation about the line undetermined
    scale, rotation, _ = umeyama_batch_fast(same, same * 2.0)
    assert np.isnan(scale[:2]).all()
    assert scale[2] == pytest.approx(2.0, rel=1e-12)
    np.testing.assert_allclose(rotation[2] @ [1, 0, 0], [1, 0, 0], atol=1e-12)


def test_one_product_scoring_equals_the_residual_test():
    rng = np.random.default_rng(1)
    n = 1024
    src = rng.uniform(-0.5, 0.5, size=(n, 3))
    tgt = 0.2 * src @ _rotations(rng, 1)[0].T + [0.1, -0.05, 0.9]
    tgt[: n // 2] = rng.uniform(-0.2, 0.2, size=(n // 2, 3)) + [0.1, -0.05, 0.9]
    idx = rng.integers(0, n, size=(128, 5))
    scale, rotation, translation = umeyama_batch(src[idx], tgt[idx])
    threshold = scale * 0.1 * 1.5
    scale[3], threshold[4] = np.nan, 0.0  # failed fits are never scored as inliers
    want = _inliers(scale, rotation, translation, threshold, src.T.copy(), tgt.T.copy())
    got = _Scorer(src, tgt).inliers(scale, rotation, translation, threshold)
    np.testing.assert_array_equal(got, want)
    assert not got[3].any() and not got[4].any() and got.any()


def _sequential(src, tgt, idx):
    diameter = 2 * np.linalg.norm(src - src.mean(0), axis=1).max()
    best, best_inliers, n_used = 0.0, None, 0
    for i in range(len(idx)):
        fit = umeyama(src[idx[i]], tgt[idx[i]])
        inl = np.linalg.norm(tgt - fit.apply(src), axis=1) < fit.scale * diameter / 10
        if inl.mean() > best:
            best, best_inliers = inl.mean(), inl
        n_used = i + 1
        if 1 - (1 - best**5) ** i > 0.99:
            break
    return best, best_inliers, n_used


@pytest.mark.parametrize(("n", "outliers", "seed"), [
    (1024, 0.0, 0), (1024, 0.3, 1), (1024, 0.6, 2), (1024, 0.85, 3), (700, 0.5, 4),
    (25_000, 0.6, 5),  # more than 16 hypotheses per chunk do not fit: several chunks
])
def test_ransac_equals_the_sequential_loop(n, outliers, seed):
    rng = np.random.default_rng(seed)
    src = rng.uniform(-0.5, 0.5, size=(n, 3))
    t = np.array([0.05, 0.02, 0.7])
    tgt = 0.18 * src @ _rotations(rng, 1)[0].T + t + rng.normal(0, 0.002, size=(n, 3))
    k = int(outliers * n)
    tgt[:k] = rng.uniform(-0.15, 0.15, size=(k, 3)) + t
    idx = np.random.default_rng(100 + seed).integers(0, n, size=(128, 5))
    best, inliers, n_used = _sequential(src, tgt, idx)
    res = ransac_umeyama(src, tgt, np.random.default_rng(100 + seed))
    assert res.n_hypotheses == n_used
    assert res.inlier_ratio == best
    np.testing.assert_array_equal(res.inliers, inliers)
    assert res.success == (best >= 0.1)
    if res.success:
        np.testing.assert_allclose(res.transform.matrix, umeyama(src[inliers], tgt[inliers]).matrix,
                                   atol=1e-12)


def test_near_collinear_samples_take_the_svd_path_and_still_equal_the_loop():
    # Points close to a line: most 5-point samples are ill-conditioned for the closed form,
    # so their hypotheses are refitted by the SVD of their (centred) points.
    rng = np.random.default_rng(21)
    n = 400
    src = np.outer(rng.uniform(-0.5, 0.5, n), [0.6, 0.0, 0.8]) + rng.normal(0, 1e-4, (n, 3))
    t = np.array([0.05, 0.02, 0.7])
    tgt = 0.18 * src @ _rotations(rng, 1)[0].T + t + rng.normal(0, 1e-4, size=(n, 3))
    tgt[:150] = rng.uniform(-0.15, 0.15, size=(150, 3)) + t
    idx = np.random.default_rng(22).integers(0, n, size=(128, 5))
    best, inliers, n_used = _sequential(src, tgt, idx)
    res = ransac_umeyama(src, tgt, np.random.default_rng(22))
    assert (res.n_hypotheses, res.inlier_ratio) == (n_used, best)
    np.testing.assert_array_equal(res.inliers, inliers)


def _mixed_sets(rng):
    """Correspondence sets as one frame's objects give them, with the awkward cases."""
    sets = []
    for n, outliers in ((1024, 0.0), (700, 0.5), (900, 0.95), (300, 0.2)):
        src = rng.uniform(-0.5, 0.5, size=(n, 3))
        t = rng.normal(0, 0.2, 3) + [0, 0, 0.8]
        tgt = 0.2 * src @ _rotations(rng, 1)[0].T + t + rng.normal(0, 0.002, size=(n, 3))
        k = int(outliers * n)
        tgt[:k] = rng.uniform(-0.15, 0.15, size=(k, 3)) + t
        sets.append((src, tgt))
    sets[3][0][:10] = np.nan  # non-finite rows are left out
    sets.insert(1, (np.zeros((2, 3)), np.zeros((2, 3))))  # too few points: no draw at all
    sets.insert(3, (np.ones((50, 3)), np.ones((50, 3))))  # all points alike: no fit
    sets.append((sets[0][0].astype(np.float32), sets[0][1].astype(np.float32)))
    return sets


def test_many_sets_in_one_call_equal_one_call_each():
    sets = _mixed_sets(np.random.default_rng(30))
    rng_many, rng_each = np.random.default_rng(31), np.random.default_rng(31)
    many = ransac_umeyama_many(sets, rng_many)
    each = [ransac_umeyama(src, tgt, rng_each) for src, tgt in sets]
    assert rng_many.random() == rng_each.random()  # the same draws, in the same order
    assert [r.success for r in many] == [True, False, True, False, False, True, True]
    for a, b in zip(many, each, strict=True):
        assert (a.success, a.n_hypotheses, a.inlier_ratio) == (b.success, b.n_hypotheses,
                                                               b.inlier_ratio)
        np.testing.assert_array_equal(a.inliers, b.inliers)
        np.testing.assert_allclose(a.transform.matrix, b.transform.matrix, atol=1e-12)
    # And each answer is the plain loop's, whatever the set's neighbours in the call.
    rng = np.random.default_rng(31)
    for (src, tgt), res in zip(sets, many, strict=True):
        ok = np.isfinite(src).all(axis=1)
        if ok.sum() < 3:
            assert res.n_hypotheses == 0 and not res.success
            continue
        idx = rng.integers(0, ok.sum(), size=(128, 5))
        best, inliers, n_used = _sequential(src[ok].astype(np.float64),
                                            tgt[ok].astype(np.float64), idx)
        assert res.n_hypotheses == n_used
        if inliers is None:  # no hypothesis had an inlier (all points alike)
            assert best == 0.0 and not res.inliers.any()
        else:
            np.testing.assert_array_equal(res.inliers[ok], inliers)


def test_many_with_no_sets_and_mismatched_shapes():
    assert ransac_umeyama_many([], np.random.default_rng(0)) == []
    with pytest.raises(ValueError, match="same shape"):
        ransac_umeyama_many([(np.zeros((5, 3)), np.zeros((4, 3)))], np.random.default_rng(0))


def test_every_hypothesis_is_the_umeyama_of_its_sample():
    # Points close to a line: many 5-point samples are ill-conditioned for the closed form and
    # take the SVD path; their rotation about the line rests on the 1e-3 spread alone.
    rng = np.random.default_rng(40)
    line = np.outer(rng.uniform(-0.5, 0.5, 300), [0.6, 0.0, 0.8]) + rng.normal(0, 1e-3, (300, 3))
    sets = [_mixed_sets(rng)[0], (line, 0.2 * line @ _rotations(rng, 1)[0].T + [0, 0, 0.8])]
    scorers = [_Scorer(src, tgt) for src, tgt in sets]
    draws = [rng.integers(0, len(src), size=(128, 5)) for src, _ in sets]
    scale, rotation, translation = _fit_hypotheses(scorers, draws)
    for j, ((src, tgt), idx) in enumerate(zip(sets, draws, strict=True)):
        s, r, t = umeyama_batch(src[idx], tgt[idx])
        # (Samples of one or two distinct points have no defined rotation at all.)
        ok = np.array([len(set(row)) >= 3 for row in idx.tolist()])
        sl = slice(128 * j, 128 * (j + 1))
        np.testing.assert_allclose(scale[sl][ok], s[ok], rtol=1e-8)
        np.testing.assert_allclose(rotation[sl][ok], r[ok], atol=1e-7)
        # In the centred frame: t_c = t + s R mean_src - mean_tgt.
        t_c = t + s[:, None] * np.einsum("hij,j->hi", r, src.mean(0)) - tgt.mean(0)
        np.testing.assert_allclose(translation[sl][ok], t_c[ok], atol=1e-9)
