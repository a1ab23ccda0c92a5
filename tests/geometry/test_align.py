import numpy as np
import pytest

from spdpose.geometry.align import _count_rows, _Scorer, ransac_umeyama, umeyama, umeyama_batch
from spdpose.geometry.rotations import rotation_angle_deg

from ..scenes import rotation_xyz


def _known(rng, n=1024):
    src = rng.uniform(-0.5, 0.5, size=(n, 3))
    rot = rotation_xyz(25, -60, 130)
    scale, t = 0.23, np.array([0.12, -0.07, 0.85])
    return src, rot, scale, t, scale * src @ rot.T + t


def test_umeyama_recovers_exact_similarity():
    src, rot, scale, t, tgt = _known(np.random.default_rng(0), 50)
    fit = umeyama(src, tgt)
    assert fit.scale == pytest.approx(scale, rel=1e-12)
    np.testing.assert_allclose(fit.rotation, rot, atol=1e-12)
    np.testing.assert_allclose(fit.translation, t, atol=1e-12)
    np.testing.assert_allclose(fit.apply(src), tgt, atol=1e-12)


def test_umeyama_never_returns_a_reflection():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(40, 3))
    tgt = src * np.array([-1.0, 1.0, 1.0])  # a mirror image: best proper rotation is not it
    fit = umeyama(src, tgt)
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(fit.rotation @ fit.rotation.T, np.eye(3), atol=1e-12)


def test_umeyama_batch_degenerate_set_gives_nan_scale():
    src = np.ones((2, 5, 3))
    src[1] = np.random.default_rng(0).normal(size=(5, 3))
    scale, _, _ = umeyama_batch(src, src * 2.0)
    assert np.isnan(scale[0]) and scale[1] == pytest.approx(2.0)


def test_ransac_with_30_percent_outliers_and_2mm_noise():
    rng = np.random.default_rng(2)
    src, rot, scale, t, tgt = _known(rng)
    tgt = tgt + rng.normal(0, 0.002, size=tgt.shape)
    outliers = rng.random(len(src)) < 0.3
    tgt[outliers] = rng.uniform(-0.3, 0.3, size=(outliers.sum(), 3)) + t
    res = ransac_umeyama(src, tgt, np.random.default_rng(3))
    assert res.success
    assert rotation_angle_deg(res.transform.rotation, rot) < 0.5
    assert np.linalg.norm(res.transform.translation - t) < 0.002
    assert abs(res.transform.scale / scale - 1) < 0.005
    assert res.inlier_ratio == pytest.approx(res.inliers.mean())
    assert not res.inliers[outliers].mean() > 0.1


def test_ransac_with_95_percent_outliers_reports_failure():
    rng = np.random.default_rng(4)
    src, _, _, t, tgt = _known(rng)
    outliers = rng.permutation(len(src))[: int(0.95 * len(src))]
    tgt[outliers] = rng.uniform(-0.3, 0.3, size=(len(outliers), 3)) + t
    res = ransac_umeyama(src, tgt, np.random.default_rng(5))
    assert not res.success
    assert res.inlier_ratio < 0.1
    np.testing.assert_array_equal(res.transform.matrix, np.eye(4))


def _sequential_reference(src, tgt, idx):
    """The reference procedure as a plain loop over the same hypotheses."""
    diameter = 2 * np.linalg.norm(src - src.mean(0), axis=1).max()
    best, best_inliers, n_used = 0.0, None, 0
    for i in range(len(idx)):
        fit = umeyama(src[idx[i]], tgt[idx[i]])
        res = np.linalg.norm(tgt - fit.apply(src), axis=1)
        inl = res < fit.scale * diameter / 10
        ratio = inl.mean()
        if ratio > best:
            best, best_inliers = ratio, inl
        n_used = i + 1
        if 1 - (1 - best**5) ** i > 0.99:
            break
    return best, best_inliers, n_used


@pytest.mark.parametrize("outlier_ratio", [0.0, 0.5, 0.75, 0.97])
def test_vectorised_ransac_equals_the_sequential_loop(outlier_ratio):
    rng = np.random.default_rng(6)
    src, _, _, t, tgt = _known(rng, 300)
    k = int(outlier_ratio * len(src))
    tgt[:k] = rng.uniform(-0.3, 0.3, size=(k, 3)) + t
    idx = np.random.default_rng(7).integers(0, len(src), size=(128, 5))
    best, inliers, n_used = _sequential_reference(src, tgt, idx)
    res = ransac_umeyama(src, tgt, np.random.default_rng(7))
    assert res.n_hypotheses == n_used
    assert res.inlier_ratio == pytest.approx(best)
    np.testing.assert_array_equal(res.inliers, inliers)
    if best < 0.1:  # the reference gives up: identity pose
        assert not res.success
        np.testing.assert_array_equal(res.transform.matrix, np.eye(4))
    else:
        ref = umeyama(src[inliers], tgt[inliers])
        np.testing.assert_allclose(res.transform.matrix, ref.matrix, atol=1e-12)


def test_ransac_is_reproducible_with_a_seed():
    rng = np.random.default_rng(8)
    src, _, _, t, tgt = _known(rng)
    tgt[:400] = rng.uniform(-0.3, 0.3, size=(400, 3)) + t
    a = ransac_umeyama(src, tgt, np.random.default_rng(11))
    b = ransac_umeyama(src, tgt, np.random.default_rng(11))
    np.testing.assert_array_equal(a.transform.matrix, b.transform.matrix)


def test_ransac_degenerate_inputs_do_not_crash():
    rng = np.random.default_rng(9)
    same = np.zeros((100, 3))
    res = ransac_umeyama(same, same, rng)
    assert not res.success and np.isfinite(res.transform.matrix).all()
    res = ransac_umeyama(np.zeros((2, 3)), np.zeros((2, 3)), rng)
    assert not res.success
    src, rot, scale, t, tgt = _known(rng, 200)
    src[:10] = np.nan
    res = ransac_umeyama(src, tgt, rng)
    assert res.success and rotation_angle_deg(res.transform.rotation, rot) < 1e-6
    assert not res.inliers[:10].any()


def _rod(rng, n=500):
    """A solid five times longer (NOCS x) than wide, its long axis seen along the optical axis
    (camera z) 1.3 m away: most of its points lie near that axis.
    """
    src = rng.uniform(-0.5, 0.5, size=(n, 3)) * np.array([1.0, 0.2, 0.2])
    rot = rotation_xyz(0, -90, 0)  # NOCS x -> camera z
    assert np.allclose(rot @ [1, 0, 0], [0, 0, 1])
    return src, 0.2 * src @ rot.T + np.array([0.02, -0.01, 1.3])


def _collinear_target(src, tgt):
    """Every point on the optical axis: what back-projection with fx = fy = 1e308 gives."""
    out = tgt.copy()
    out[:, :2] = 0.0
    return src, out


def _flattened_target(src, tgt):
    """The solid's points pressed onto a plane (x = 0, as with fx = 1e308 alone)."""
    out = tgt.copy()
    out[:, 0] = 0.0
    return src, out


def _collinear_source(src, tgt):
    """NOCS coordinates all on the rod's axis."""
    out = src.copy()
    out[:, 1:] = 0.0
    return out, tgt


@pytest.mark.parametrize("degrade", [_collinear_target, _flattened_target, _collinear_source])
def test_ransac_on_degenerate_correspondences_fails(degrade):
    """No similarity is determined (a free rotation about a line) or meaningful (a solid fitted
    onto a plane), though most points lie within the inlier distance: fit_failed.
    """
    src, tgt = degrade(*_rod(np.random.default_rng(12)))
    res = ransac_umeyama(src, tgt, np.random.default_rng(3))
    assert res.inlier_ratio > 0.5
    assert not res.success
    np.testing.assert_array_equal(res.transform.matrix, np.eye(4))


def test_the_rod_itself_is_a_fit():
    src, tgt = _rod(np.random.default_rng(12))
    res = ransac_umeyama(src, tgt, np.random.default_rng(3))
    assert res.success and res.transform.scale == pytest.approx(0.2, rel=1e-9)
    np.testing.assert_allclose(res.transform.rotation, rotation_xyz(0, -90, 0), atol=1e-12)


def test_ransac_on_one_visible_face_is_still_a_fit():
    """Coplanar source and target points (one face of a box) determine the similarity."""
    rng = np.random.default_rng(13)
    face = rng.uniform(-0.5, 0.5, size=(300, 3))
    face[:, 1] = 0.5  # the top face y = 0.5 of the NOCS cube
    rot = rotation_xyz(25, -60, 130)
    tgt = 0.23 * face @ rot.T + np.array([0.12, -0.07, 0.85])
    res = ransac_umeyama(face, tgt, np.random.default_rng(4))
    assert res.success and res.inlier_ratio == 1.0
    np.testing.assert_allclose(res.transform.rotation, rot, atol=1e-12)
    assert res.transform.scale == pytest.approx(0.23, rel=1e-9)
    np.testing.assert_allclose(res.transform.translation, [0.12, -0.07, 0.85], atol=1e-9)


def test_a_thin_but_solid_object_is_a_fit():
    """A rod 1 mm thick and 20 cm long, to float32 depth precision: not degenerate."""
    rng = np.random.default_rng(14)
    src = rng.uniform(-0.5, 0.5, size=(400, 3)) * np.array([1.0, 0.005, 0.005])
    tgt = (0.2 * src + np.array([0.0, 0.0, 1.3])).astype(np.float32)
    res = ransac_umeyama(src, tgt, np.random.default_rng(5))
    assert res.success
    assert res.transform.scale == pytest.approx(0.2, rel=1e-4)


@pytest.mark.parametrize("mirror", [False, True])
def test_refit_from_feature_moments_equals_umeyama_of_the_subset(mirror):
    # The refit sums the scorer's centred features over the inliers instead of gathering them;
    # a mirrored target forces the reflection branch (det(U) det(V) < 0).
    rng = np.random.default_rng(12)
    src, _, _, _, tgt = _known(rng, 400)
    if mirror:
        tgt = tgt * np.array([-1.0, 1.0, 1.0])
    mask = rng.random(len(src)) < 0.3
    fit = _Scorer(src, tgt).refit(mask)
    ref = umeyama(src[mask], tgt[mask])
    np.testing.assert_allclose(fit.matrix, ref.matrix, atol=1e-12)
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0)


@pytest.mark.parametrize("n", [907, 70_000])
def test_inlier_counts_match_boolean_sums_on_both_paths(n):
    # Byte sums in uint16 below 65536 points, plain sums above (where uint16 would wrap).
    mask = np.random.default_rng(n).random((5, n)) < 0.97
    mask[0] = True
    np.testing.assert_array_equal(_count_rows(mask), mask.sum(axis=1))
