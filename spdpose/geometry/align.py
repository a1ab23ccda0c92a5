"""Similarity transforms between NOCS coordinates and camera points: Umeyama and RANSAC.

Pure numpy, float64 inside. RANSAC follows the reference procedure of the SPD/NOCS evaluation
(5-point hypotheses, at most 128 of them, inlier threshold a tenth of the NOCS diameter scaled to
the camera, early stop at 99 % confidence, refit on the best inliers, failure below 10 % inliers),
but scores all hypotheses in one vectorised pass, and :func:`ransac_umeyama_many` fits all the
objects of a frame in one call (the same draws and answers as one call per object).

Speed (1024 correspondences, 128 hypotheses): at this size numpy's per-call overhead, not the
arithmetic, is most of the cost, so the work is arranged in few, large operations. Each point
gets 17 centred features once (:class:`_Scorer`); a sample's moments are sums of its points'
features; the hypotheses' 3x3 fits use Horn's closed-form quaternion solution (the largest
eigenvalue of a 4x4 symmetric matrix, from the singular values by the trigonometric cubic
formula and a Newton polish on the characteristic polynomial, and the rotation from the
adjugate) instead of one LAPACK SVD per hypothesis, with the SVD kept for the rare
ill-conditioned sample; scoring is one matrix product of the features with per-hypothesis
coefficients. Both give the reference's answers up to rounding (tested against the SVD and
against a plain per-hypothesis loop). The final refit is the SVD Umeyama of the best inliers,
with their moments summed from the same features (one matrix-vector product); hypotheses are
scored in chunks of 16, 48 and 64 so that an early stop skips the rest. Fitting several objects
in one call shares the closed-form fits, the coefficients and the refit SVD among them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Similarity:
    """A similarity transform ``target = scale * rotation @ source + translation``.

    Attributes:
        scale: float, target units per source unit (m per NOCS unit).
        rotation: (3, 3) float64, a proper rotation (det +1).
        translation: (3,) float64, target units (m).
    """

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    @property
    def matrix(self) -> np.ndarray:
        """(4, 4) float64 sRT: scale * rotation in the upper-left block, translation last column."""
        m = np.eye(4)
        m[:3, :3] = self.scale * self.rotation
        m[:3, 3] = self.translation
        return m

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map (N, 3) source points to the target frame."""
        return self.scale * np.asarray(points, np.float64) @ self.rotation.T + self.translation

    @staticmethod
    def identity() -> Similarity:
        """The identity transform (the reference's answer when no pose could be fitted)."""
        return Similarity(1.0, np.eye(3), np.zeros(3))


@dataclass(frozen=True)
class RansacResult:
    """Outcome of :func:`ransac_umeyama`.

    Attributes:
        transform: the refitted similarity, or the identity when ``success`` is False.
        success: False when the best hypothesis had fewer inliers than the minimum ratio, no
            hypothesis could be formed, or its inliers are degenerate (:func:`_degenerate`).
        inlier_ratio: inlier fraction of the best hypothesis, in [0, 1].
        inliers: (N,) bool, the inliers of the best hypothesis (used for the refit).
        n_hypotheses: hypotheses the sequential procedure would have evaluated before stopping.
    """

    transform: Similarity
    success: bool
    inlier_ratio: float
    inliers: np.ndarray
    n_hypotheses: int


def umeyama_batch(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, ...]:
    """Least-squares similarity for a batch of correspondence sets (Umeyama 1991).

    Args:
        source: (B, K, 3) points, e.g. NOCS coordinates.
        target: (B, K, 3) corresponding points, e.g. camera-frame metres.

    Returns:
        scale (B,), rotation (B, 3, 3), translation (B, 3), all float64. A set whose source
        points all coincide gets scale NaN (no transform is defined).
    """
    src = np.asarray(source, dtype=np.float64)
    tgt = np.asarray(target, dtype=np.float64)
    mu_s = src.mean(axis=1)
    mu_t = tgt.mean(axis=1)
    cs = src - mu_s[:, None, :]
    ct = tgt - mu_t[:, None, :]
    k = src.shape[1]
    cov = np.ascontiguousarray(np.swapaxes(ct, 1, 2)) @ cs / k
    var_s = (cs**2).sum(axis=(1, 2)) / k
    return _similarity_from_moments(cov, var_s, mu_s, mu_t)


def _similarity_from_moments(cov: np.ndarray, var_s: np.ndarray, mu_s: np.ndarray,
                             mu_t: np.ndarray) -> tuple[np.ndarray, ...]:
    """Umeyama's similarity from a batch's moments.

    Args:
        cov: (B, 3, 3) cross-covariance, target i by source j.
        var_s: (B,) source variance (mean squared distance from the source mean).
        mu_s, mu_t: (B, 3) source and target means.

    Returns:
        scale (B,), rotation (B, 3, 3), translation (B, 3); scale NaN where var_s is ~0.
    """
    u, d, vt = np.linalg.svd(cov)
    rotation = u @ vt
    # A reflection would fit better than any rotation: flip the weakest axis instead
    # (u diag(1, 1, -1) vt = u vt - 2 u_3 vt_3^T).
    flip = np.flatnonzero((_det3(rotation) if len(cov) > 16 else np.linalg.det(rotation)) < 0.0)
    if flip.size:
        d[flip, -1] *= -1.0
        rotation[flip] -= 2.0 * u[flip, :, -1:] * vt[flip, -1:, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(var_s > 1e-18, d.sum(axis=1) / var_s, np.nan)
    translation = mu_t - scale[:, None] * np.einsum("bij,bj->bi", rotation, mu_s)
    return scale, rotation, translation


def umeyama(source: np.ndarray, target: np.ndarray) -> Similarity:
    """Least-squares similarity ``target ~ s R source + t`` for (N, 3) correspondences, N >= 3."""
    scale, rotation, translation = umeyama_batch(source[None], target[None])
    return Similarity(float(scale[0]), rotation[0], translation[0])


def _horn_coefficients() -> np.ndarray:
    """(3, 3, 4, 4) constant C with Horn's matrix N = einsum('bij,ijkl->bkl', S, C), where
    S[i, j] = sum over points of source_i * target_j (centred).
    """
    c = np.zeros((3, 3, 4, 4))
    x, y, z = 0, 1, 2
    entries = {  # (k, l): [(sign, i, j), ...] for the upper triangle of N
        (0, 0): [(1, x, x), (1, y, y), (1, z, z)],
        (0, 1): [(1, y, z), (-1, z, y)],
        (0, 2): [(1, z, x), (-1, x, z)],
        (0, 3): [(1, x, y), (-1, y, x)],
        (1, 1): [(1, x, x), (-1, y, y), (-1, z, z)],
        (1, 2): [(1, x, y), (1, y, x)],
        (1, 3): [(1, z, x), (1, x, z)],
        (2, 2): [(-1, x, x), (1, y, y), (-1, z, z)],
        (2, 3): [(1, y, z), (1, z, y)],
        (3, 3): [(-1, x, x), (-1, y, y), (1, z, z)],
    }
    for (row, col), terms in entries.items():
        for sign, i, j in terms:
            c[i, j, row, col] += sign
            if row != col:
                c[i, j, col, row] += sign
    return c


#: Horn's N = cov.reshape(9) @ _HORN_COV for the cross-covariance cov (target i, source j).
_HORN_COV = _horn_coefficients().transpose(1, 0, 2, 3).reshape(9, 16)
#: R.ravel() = (q q^T).ravel() @ _QUAT_TO_ROT for a unit quaternion q = (w, x, y, z).
_QUAT_TO_ROT = np.zeros((16, 9))
for _i, _j, _entries in (
    (0, 0, ((0, 0, 1), (1, 1, 1), (2, 2, -1), (3, 3, -1))),
    (0, 1, ((1, 2, 2), (0, 3, -2))),
    (0, 2, ((1, 3, 2), (0, 2, 2))),
    (1, 0, ((1, 2, 2), (0, 3, 2))),
    (1, 1, ((0, 0, 1), (1, 1, -1), (2, 2, 1), (3, 3, -1))),
    (1, 2, ((2, 3, 2), (0, 1, -2))),
    (2, 0, ((1, 3, 2), (0, 2, -2))),
    (2, 1, ((2, 3, 2), (0, 1, 2))),
    (2, 2, ((0, 0, 1), (1, 1, -1), (2, 2, -1), (3, 3, 1))),
):
    for _a, _b, _c in _entries:
        _QUAT_TO_ROT[4 * _a + _b, 3 * _i + _j] = _c
#: Below this conditioning (product of eigen-gaps over |S|^3, about 0.5 % of random 5-point
#: samples) a hypothesis is fitted by SVD: its rotation is ill-determined (near-collinear points).
_MIN_CONDITION = 1e-2


def _det3(a: np.ndarray) -> np.ndarray:
    """Determinants of (..., 3, 3) arrays, written out (no LAPACK call per matrix)."""
    return (a[..., 0, 0] * (a[..., 1, 1] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 1])
            - a[..., 0, 1] * (a[..., 1, 0] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 0])
            + a[..., 0, 2] * (a[..., 1, 0] * a[..., 2, 1] - a[..., 1, 1] * a[..., 2, 0]))


def umeyama_batch_fast(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, ...]:
    """:func:`umeyama_batch` without a LAPACK SVD per set: Horn's quaternion solution.

    The rotation maximising sum_k ct_k . R cs_k is the eigenvector of the largest eigenvalue of
    Horn's 4x4 matrix N, and that eigenvalue is Umeyama's trace(D S) (the singular values of the
    covariance, the smallest negated when its determinant is negative), so scale and rotation
    equal Umeyama's. The eigenvalue starts from the singular values (eigenvalues of the 3x3
    S^T S by the trigonometric formula), is polished by two Newton steps on N's characteristic
    polynomial, and q q^T of the eigenvector q is adj(N - lambda I) over its trace (by
    Cayley-Hamilton), which gives the rotation directly. Sets whose eigenvalue is nearly
    repeated (product of the gaps below 1e-2 |S|^3: the rotation is ill-determined, e.g.
    near-collinear samples) or is not a root to ``|N q q^T - lambda q q^T| < 1e-10 |S|`` are
    fitted by :func:`umeyama_batch` instead.

    Args:
        source: (B, K, 3) points.
        target: (B, K, 3) corresponding points.

    Returns:
        scale (B,), rotation (B, 3, 3), translation (B, 3), float64; scale NaN for a set whose
        source points coincide.
    """
    src = np.asarray(source, dtype=np.float64)
    tgt = np.asarray(target, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        return _horn_fit(np.concatenate([src, tgt], axis=2))


def _horn_fit(both: np.ndarray) -> tuple[np.ndarray, ...]:
    """:func:`umeyama_batch_fast` of (B, K, 6) float64 sets (source xyz, target xyz)."""
    k = both.shape[1]
    mu = np.full(k, 1.0 / k) @ both  # (B, 6); a matrix product beats a middle-axis sum
    c = both - mu[:, None, :]
    # (Contiguous operands: numpy's stacked matmul is several times slower on transposed views.)
    cov = np.ascontiguousarray(np.swapaxes(c, 1, 2)) @ c * (1.0 / k)  # (B, 6, 6)
    var_s = cov[:, 0, 0] + cov[:, 1, 1] + cov[:, 2, 2]
    scale, rotation, translation, redo = _horn_from_moments(
        np.ascontiguousarray(cov[:, 3:, :3]), var_s, mu[:, :3], mu[:, 3:])
    if redo.size:
        scale[redo], rotation[redo], translation[redo] = umeyama_batch(both[redo, :, :3],
                                                                       both[redo, :, 3:])
    return scale, rotation, translation


def _horn_from_moments(cov: np.ndarray, var_s: np.ndarray, mu_s: np.ndarray,
                       mu_t: np.ndarray) -> tuple[np.ndarray, ...]:
    """Horn's closed-form similarity (:func:`umeyama_batch_fast`) from a batch's moments.

    Args:
        cov: (B, 3, 3) cross-covariance, target i by source j (C-contiguous).
        var_s: (B,) source variance.
        mu_s, mu_t: (B, 3) source and target means.

    Returns:
        scale (B,), rotation (B, 3, 3), translation (B, 3), and the (R,) indices of the sets
        whose closed form is not trusted (ill-conditioned; their source variance is not ~0):
        the caller refits those by :func:`umeyama_batch`. Scale is NaN where var_s is ~0.
    """
    b = cov.shape[0]
    s = cov  # Horn's S (source i, target j) is cov^T; _HORN_COV and the formulas below use cov
    n = (s.reshape(b, 9) @ _HORN_COV).reshape(b, 4, 4)
    # Singular values of S from the eigenvalues of S S^T (trigonometric formula; S^T S has them).
    a = s @ np.ascontiguousarray(np.swapaxes(s, 1, 2))
    q = (a[:, 0, 0] + a[:, 1, 1] + a[:, 2, 2]) * (1.0 / 3.0)
    a_dev = a - q[:, None, None] * np.eye(3)
    p2_dev = (a_dev * a_dev).reshape(b, 9).sum(axis=1)
    p = np.sqrt(p2_dev * (1.0 / 6.0))
    dets = _det3(np.concatenate([a_dev, s]))
    r = np.clip(dets[:b] / (2.0 * p**3), -1.0, 1.0)
    r[~(p > 0)] = 0.0
    phi = np.arccos(r) * (1.0 / 3.0)
    e1 = q + 2.0 * p * np.cos(phi)
    e3 = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    sig = np.sqrt(np.maximum(np.stack([e1, 3.0 * q - e1 - e3, e3]), 0.0))
    lam = sig[0] + sig[1] + np.copysign(sig[2], dets[b:])
    # Newton polish on det(N - lambda I) = l^4 + c2 l^2 + c1 l + c0 (N is traceless).
    n2 = n @ n
    p2 = (n * n).reshape(b, 16).sum(axis=1)
    p3 = (n2 * n).reshape(b, 16).sum(axis=1)
    p4 = (n2 * n2).reshape(b, 16).sum(axis=1)
    c2, c1, c0 = -0.5 * p2, p3 * (-1.0 / 3.0), 0.125 * p2 * p2 - 0.25 * p4
    for _ in range(2):
        f = ((lam * lam + c2) * lam + c1) * lam + c0
        df = (4.0 * lam * lam + 2.0 * c2) * lam + c1
        step = f / df
        step[~np.isfinite(step)] = 0.0
        lam = lam - step
    # Eigenvector: a column of adj(A), A = N - lambda I; by Cayley-Hamilton (tr N = 0)
    # adj(A) = -(A^3 - t1 A^2 + t2 A - t3 I) with t1..t3 the elementary symmetric functions
    # of A's eigenvalues, here from the (shifted) power sums of N.
    l2 = lam * lam
    tr1 = -4.0 * lam
    tr2 = p2 + 4.0 * l2
    tr3 = p3 - 3.0 * lam * p2 - 4.0 * l2 * lam
    t2 = 0.5 * (tr1 * tr1 - tr2)
    t3 = (tr1 * tr1 * tr1 - 3.0 * tr1 * tr2 + 2.0 * tr3) * (1.0 / 6.0)
    # A^2 = N^2 - 2 lam N + lam^2 I, A^3 = N^3 - 3 lam N^2 + 3 lam^2 N - lam^3 I.
    n3 = n2 @ n
    eye = np.eye(4)
    adj = -(n3 + (-3.0 * lam - tr1)[:, None, None] * n2
            + (3.0 * l2 + 2.0 * tr1 * lam + t2)[:, None, None] * n
            + (-l2 * lam - tr1 * l2 - t2 * lam - t3)[:, None, None] * eye)
    # At a simple root, adj(A) = c q q^T with c = trace(adj(A)) (the product of the other
    # eigenvalues of A), so q q^T, and from it the rotation, needs no column choice or norm.
    tr_adj = adj[:, 0, 0] + adj[:, 1, 1] + adj[:, 2, 2] + adj[:, 3, 3]
    rotation = ((adj.reshape(b, 16) @ _QUAT_TO_ROT) / tr_adj[:, None]).reshape(b, 3, 3)
    scale = np.where(var_s > 1e-18, lam / var_s, np.nan)
    size = np.sqrt(0.25 * p2)  # |S|_F (p2 = 4 |S|_F^2)
    condition = np.abs(tr_adj) / size**3
    # The eigenvalue is only trusted when it is a root: the trigonometric start can miss a
    # nearly repeated root, and Newton then wanders. (N - lambda I) adj / c is f(lambda) / c
    # times the identity (Cayley-Hamilton), so its norm is N q q^T = lambda q q^T's residual.
    f = ((lam * lam + c2) * lam + c1) * lam + c0
    residual = 2.0 * np.abs(f) / (np.abs(tr_adj) * size)
    translation = mu_t - scale[:, None] * np.einsum("bij,bj->bi", rotation, mu_s)
    trusted = (condition > _MIN_CONDITION) & (residual < 1e-10)
    return scale, rotation, translation, np.flatnonzero(~trusted & (var_s > 1e-18))


def _inliers(scale, rotation, translation, threshold, src_t, tgt_t) -> np.ndarray:
    """(H, N) bool: residual of each point under each hypothesis below its threshold.

    Args:
        src_t, tgt_t: (3, N) transposed points (matrix products beat einsum here by 30x).
    """
    pred = (scale[:, None, None] * rotation) @ src_t
    pred += translation[:, :, None]
    return np.linalg.norm(tgt_t[None] - pred, axis=1) < threshold[:, None]


#: Largest M*N*K that OpenBLAS runs on one thread (its default GEMM threshold, 4 x 65536).
_BLAS_ONE_THREAD = 262_144


class _Scorer:
    """Inlier tests of many hypotheses against one correspondence set, as one matrix product.

    With both point sets centred (P = source - mean, Q = target - mean) and the hypothesis
    ``G = s R``, ``e = t + G mean_s - mean_t``, the squared residual is
    ``|Q|^2 + s^2 |P|^2 + |e|^2 - 2 Q.G P - 2 Q.e + 2 e.G P``: a product of 17 features per point
    with 17 coefficients per hypothesis. ``residual^2 < threshold^2`` is the reference's
    ``residual < threshold`` up to rounding (centring keeps the cancellation at ~1e-16 of the
    object's squared size).
    """

    def __init__(self, src: np.ndarray, tgt: np.ndarray):
        n = src.shape[0]
        # (A matrix product: numpy's axis-0 reductions of (N, 3) arrays are ~10x slower.)
        weights = np.full(n, 1.0 / n)
        self.mu_s = weights @ src
        self.mu_t = weights @ tgt
        feats = np.empty((17, n))
        q = feats[9:12]
        p = feats[12:15]
        np.subtract(tgt.T, self.mu_t[:, None], out=q)
        np.subtract(src.T, self.mu_s[:, None], out=p)
        np.multiply(q[:, None, :], p[None, :, :], out=feats[:9].reshape(3, 3, n))
        feats[15] = (q * q).sum(axis=0)
        feats[16] = (p * p).sum(axis=0)
        self.feats = feats
        #: (N, 17) contiguous copy, for gathering the features of sampled points.
        self.rows = np.ascontiguousarray(feats.T)
        #: 2 x the largest distance of a source point from the source centroid.
        self.diameter = 2.0 * float(np.sqrt(feats[16].max()))

    def subset_means(self, inliers: np.ndarray) -> np.ndarray | None:
        """(17,) means of the centred features over an inlier subset; None for an empty one.

        They give the subset's means, cross-covariance and source variance (:func:`_refit`)
        in one matrix-vector product instead of gathering the subset's points.

        Args:
            inliers: (N,) bool.
        """
        k = float(np.count_nonzero(inliers))
        if k < 1:
            return None
        return self.feats @ inliers.astype(np.float64) * (1.0 / k)

    def refit(self, inliers: np.ndarray) -> Similarity:
        """Umeyama's similarity of the inlier subset (:func:`umeyama_batch`'s SVD of its
        moments); scale NaN for an empty subset.
        """
        return _refit([self], [inliers])[0]

    def inliers(self, scale, rotation, translation, threshold) -> np.ndarray:
        """(H, N) bool, as :func:`_inliers`."""
        return self.test(*self.coefficients(scale, rotation, translation, threshold))

    def coefficients(self, scale, rotation, translation, threshold) -> tuple[np.ndarray, ...]:
        """(H, 17) coefficients and (H,) limits of H hypotheses for :meth:`test`.

        Args:
            translation: (H, 3) in the camera frame (m), as :class:`Similarity`'s.
        """
        g = scale[:, None, None] * rotation
        centred = translation + np.einsum("hij,j->hi", g, self.mu_s) - self.mu_t
        return _coefficients(scale, rotation, centred, threshold)

    def test(self, coef: np.ndarray, limit: np.ndarray) -> np.ndarray:
        """(H, N) bool: the inlier test of :meth:`coefficients`' rows."""
        # Products small enough for one BLAS thread: a multi-threaded OpenBLAS call here
        # fights onnxruntime's spinning threads (and anything else running) and can take
        # 10-30x longer on a busy machine.
        rows = max(1, _BLAS_ONE_THREAD // (17 * self.feats.shape[1]))
        if len(coef) <= rows:
            return coef @ self.feats < limit[:, None]
        out = np.empty((len(coef), self.feats.shape[1]))
        for i in range(0, len(coef), rows):
            np.matmul(coef[i:i + rows], self.feats, out=out[i:i + rows])
        return out < limit[:, None]


def _coefficients(scale, rotation, translation, threshold) -> tuple[np.ndarray, ...]:
    """(H, 17) coefficients and (H,) limits of H hypotheses for :meth:`_Scorer.test`.

    Computed for all hypotheses (of all sets) at once: per chunk, these small-array operations
    would cost as much as the product they prepare.

    Args:
        scale (H,), rotation (H, 3, 3): the hypotheses.
        translation: (H, 3), in the frame of the centred points (``e`` of :class:`_Scorer`:
            ``t + s R mean_s - mean_t``).
        threshold: (H,) inlier distance (m); a hypothesis with threshold <= 0 or a non-finite
            fit has no inliers.
    """
    g = scale[:, None, None] * rotation
    e = translation
    coef = np.empty((len(scale), 17))
    coef[:, :9] = -2.0 * g.reshape(-1, 9)
    coef[:, 9:12] = -2.0 * e
    coef[:, 12:15] = 2.0 * np.einsum("hij,hi->hj", g, e)
    coef[:, 15] = 1.0
    coef[:, 16] = scale * scale
    bad = ~np.isfinite(coef).all(axis=1)
    coef[bad] = 0.0
    const = np.einsum("hi,hi->h", e, e)
    limit = threshold * threshold - const
    limit[bad | ~(threshold > 0)] = -1.0  # never an inlier (the product is 0 there)
    return coef, limit


#: Hypotheses scored per chunk before the early-stop test (16, then 48, then the rest).
_CHUNKS = (16, 48)


def _count_rows(mask: np.ndarray) -> np.ndarray:
    """(H,) true entries per row of an (H, N) bool array."""
    if mask.shape[1] < 65536:  # byte sums in uint16 are exact there, and 3-4x faster than bool sums
        return mask.view(np.uint8).sum(axis=1, dtype=np.uint16)
    return mask.sum(axis=1)


def ransac_umeyama(
    source: np.ndarray,
    target: np.ndarray,
    rng: np.random.Generator,
    *,
    max_hypotheses: int = 128,
    sample_size: int = 5,
    threshold_ratio: float = 0.1,
    confidence: float = 0.99,
    min_inlier_ratio: float = 0.1,
) -> RansacResult:
    """Robust similarity from NOCS coordinates to camera points, as in the SPD reference.

    Hypotheses draw ``sample_size`` correspondences with replacement. A point is an inlier of a
    hypothesis when its residual is below ``scale * threshold_ratio * diameter`` with ``diameter``
    twice the largest distance of a source point from the source centroid. All
    ``max_hypotheses`` are drawn and scored at once; the result is the one the reference's
    sequential loop would pick: it stops after hypothesis i (0-based) once
    ``1 - (1 - best**sample_size)**i > confidence``, keeping the first best seen so far.
    Non-finite correspondences are left out (fewer than 3 finite ones: a failure).

    Args:
        source: (N, 3) NOCS coordinates (NOCS units).
        target: (N, 3) camera-frame points (m).
        rng: the random generator (pass a seeded one for reproducible fits).

    Returns:
        A :class:`RansacResult`; on failure its transform is the identity.
    """
    return ransac_umeyama_many(
        [(source, target)], rng, max_hypotheses=max_hypotheses, sample_size=sample_size,
        threshold_ratio=threshold_ratio, confidence=confidence,
        min_inlier_ratio=min_inlier_ratio)[0]


def ransac_umeyama_many(
    pairs: Sequence[tuple[np.ndarray, np.ndarray]],
    rng: np.random.Generator,
    *,
    max_hypotheses: int = 128,
    sample_size: int = 5,
    threshold_ratio: float = 0.1,
    confidence: float = 0.99,
    min_inlier_ratio: float = 0.1,
) -> list[RansacResult]:
    """:func:`ransac_umeyama` of several correspondence sets, e.g. all objects of one frame.

    The answers are those of calling :func:`ransac_umeyama` on each pair in turn with the same
    ``rng`` (the same draws in the same order, so the same hypotheses, inliers and refits, up
    to rounding). It is faster because the hypotheses of all sets are fitted, turned into
    scoring coefficients and refitted in single vectorised passes: for 5-point fits, numpy's
    per-call overhead, not arithmetic, is most of the cost.

    Args:
        pairs: (source (N_i, 3) NOCS coordinates, target (N_i, 3) camera points in m) per set.
        rng: the random generator, drawn from once per set with 3 or more finite pairs.

    Returns:
        One :class:`RansacResult` per pair, in order.
    """
    results: list[RansacResult | None] = [None] * len(pairs)
    sets = []  # (position, src, tgt, finite mask or None, N)
    for i, (source, target) in enumerate(pairs):
        src = np.asarray(source, dtype=np.float64).reshape(-1, 3)
        tgt = np.asarray(target, dtype=np.float64).reshape(-1, 3)
        if src.shape != tgt.shape:
            raise ValueError(f"source {src.shape} and target {tgt.shape} must have the same shape")
        n = src.shape[0]
        finite = None
        if n < 3 or not (np.isfinite(src).all() and np.isfinite(tgt).all()):
            # Non-finite correspondences carry no information; fitting continues without them.
            finite = np.isfinite(src).all(axis=1) & np.isfinite(tgt).all(axis=1)
            if finite.sum() < 3:
                results[i] = RansacResult(Similarity.identity(), False, 0.0, np.zeros(n, bool), 0)
                continue
            src, tgt = src[finite], tgt[finite]
        sets.append((i, src, tgt, finite, n))
    if sets:
        with np.errstate(divide="ignore", invalid="ignore"):
            fits = _ransac_sets([(s[1], s[2]) for s in sets], rng, max_hypotheses, sample_size,
                                threshold_ratio, confidence, min_inlier_ratio)
        for (i, _, _, finite, n), res in zip(sets, fits, strict=True):
            if finite is not None:
                inliers = np.zeros(n, bool)
                inliers[finite] = res.inliers
                res = RansacResult(res.transform, res.success,
                                   res.inlier_ratio * finite.sum() / n, inliers, res.n_hypotheses)
            results[i] = res
    return results  # type: ignore[return-value]


def _chunk_bounds(max_hypotheses: int, n: int) -> list[int]:
    """Hypothesis indices where scoring chunks start, and the end: 16, 48, then the rest.

    Most fits stop within the first few hypotheses; large N caps a chunk's memory.
    """
    cap = int(max(1, 2_000_000 // n))
    bounds = [0]
    for step in _CHUNKS:
        bounds.append(min(bounds[-1] + min(step, cap), max_hypotheses))
        if bounds[-1] == max_hypotheses:
            return bounds
    while bounds[-1] < max_hypotheses:
        bounds.append(min(bounds[-1] + cap, max_hypotheses))
    return bounds


def _best_hypothesis(scorer: _Scorer, coef: np.ndarray, limit: np.ndarray, sample_size: int,
                     confidence: float) -> tuple[float, np.ndarray, int]:
    """The sequential loop's pick among one set's hypotheses, scored chunk by chunk.

    Args:
        coef, limit: (H, 17) and (H,), :meth:`_Scorer.coefficients` of the set's hypotheses.

    Returns:
        The best inlier ratio, its (N,) bool inliers, and the hypotheses the loop would have
        evaluated before its early stop.
    """
    n = scorer.feats.shape[1]
    max_hypotheses = len(coef)
    bounds = _chunk_bounds(max_hypotheses, n)
    ratios = np.zeros(max_hypotheses)
    n_used = max_hypotheses
    best_prev = 0.0
    masks = []
    for start, stop in zip(bounds[:-1], bounds[1:], strict=True):
        sl = slice(start, stop)
        masks.append(scorer.test(coef[sl], limit[sl]))
        ratios[sl] = _count_rows(masks[-1]) / n
        best_so_far = np.maximum(np.maximum.accumulate(ratios[sl]), best_prev)
        best_prev = float(best_so_far[-1])
        i = np.arange(start, stop)
        done = (1.0 - (1.0 - best_so_far**sample_size) ** i) > confidence
        if done.any():
            n_used = start + int(np.argmax(done)) + 1
            break
    best = int(np.argmax(ratios[:n_used]))
    chunk = len(masks) - 1
    while bounds[chunk] > best:
        chunk -= 1
    return float(ratios[best]), masks[chunk][best - bounds[chunk]], n_used


def _moments(means: np.ndarray) -> tuple[np.ndarray, ...]:
    """Moments of point subsets from the means of their :class:`_Scorer` features.

    Args:
        means: (B, 17) feature means over each subset.

    Returns:
        cov (B, 3, 3) cross-covariance (target i by source j), var_s (B,) source variance, and
        the subsets' source and target means (B, 3) in the centred frame.
    """
    q_bar, p_bar = means[:, 9:12], means[:, 12:15]
    cov = means[:, :9].reshape(-1, 3, 3) - q_bar[:, :, None] * p_bar[:, None, :]
    var_s = means[:, 16] - (p_bar * p_bar).sum(axis=1)
    return cov, var_s, p_bar, q_bar


def _fit_hypotheses(scorers: list[_Scorer], draws: list[np.ndarray]) -> tuple[np.ndarray, ...]:
    """Umeyama similarities of every drawn sample of every set, in the centred frame.

    Args:
        scorers: one per set.
        draws: (H, K) point indices of each set's H samples.

    Returns:
        scale (S*H,), rotation (S*H, 3, 3), translation (S*H, 3): set j's hypotheses are rows
        j*H to (j+1)*H; the translation maps centred source to centred target points
        (:func:`_coefficients`).
    """
    max_hypotheses, sample_size = draws[0].shape
    # A sample's moments are sums of the scorer's centred per-point features: no gathering of
    # points, and no per-sample centring or covariance product. The hypotheses are fitted in
    # the frame of the centred points, where the scoring needs them.
    sums = [sc.rows[idx.T].sum(axis=0) for sc, idx in zip(scorers, draws, strict=True)]
    sums = (sums[0] if len(sums) == 1 else np.concatenate(sums)) * (1.0 / sample_size)
    cov, var_s, p_bar, q_bar = _moments(sums)
    scale, rotation, translation, redo = _horn_from_moments(cov, var_s, p_bar, q_bar)
    if redo.size:  # ill-conditioned samples (near-collinear): the SVD of their centred points
        owner = redo // max_hypotheses
        pts = np.concatenate([scorers[j].rows[draws[j][redo[owner == j] - j * max_hypotheses]]
                              for j in np.unique(owner).tolist()])
        scale[redo], rotation[redo], translation[redo] = umeyama_batch(pts[:, :, 12:15],
                                                                       pts[:, :, 9:12])
    return scale, rotation, translation


def _ransac_sets(sets, rng, max_hypotheses, sample_size, threshold_ratio, confidence,
                 min_inlier_ratio) -> list[RansacResult]:
    """:func:`ransac_umeyama_many` of finite (N_i, 3) float64 sets, N_i >= 3."""
    scorers = [_Scorer(src, tgt) for src, tgt in sets]
    # Every set's hypotheses are drawn (in the sets' order) and fitted up front: the result
    # does not depend on chunking, and one fit of them all costs little more than one set's.
    draws = [rng.integers(0, len(src), size=(max_hypotheses, sample_size)) for src, _ in sets]
    scale, rotation, translation = _fit_hypotheses(scorers, draws)
    if len(scorers) == 1:
        diameter = scorers[0].diameter
    else:
        diameter = np.repeat([sc.diameter for sc in scorers], max_hypotheses)
    ok = np.isfinite(scale) & (scale > 0)
    threshold = np.where(ok, scale * threshold_ratio * diameter, 0.0)
    coef, limit = _coefficients(scale, rotation, translation, threshold)
    picks = []
    for j, scorer in enumerate(scorers):
        sl = slice(j * max_hypotheses, (j + 1) * max_hypotheses)
        picks.append(_best_hypothesis(scorer, coef[sl], limit[sl], sample_size, confidence))
    fitted = [j for j, (ratio, _, _) in enumerate(picks)
              if ratio >= min_inlier_ratio and ratio > 0.0]
    refits = dict(zip(fitted, _refit([scorers[j] for j in fitted], [picks[j][1] for j in fitted]),
                      strict=True))
    results = []
    for j, (ratio, inliers, n_used) in enumerate(picks):
        fit = refits.get(j)
        if (fit is None or not np.isfinite(fit.scale) or fit.scale <= 0
                or _degenerate(scorers[j], inliers)):
            results.append(RansacResult(Similarity.identity(), False, ratio, inliers, n_used))
        else:
            results.append(RansacResult(fit, True, ratio, inliers, n_used))
    return results


#: Spread below which a point set counts as flat along an axis: 64 float32 roundings of its
#: largest coordinate (about 5 um at 1.3 m); real depth and NOCS maps vary by far more.
_FLAT_ULPS = 64 * float(np.finfo(np.float32).eps)


def _degenerate(scorer: _Scorer, inliers: np.ndarray) -> bool:
    """Whether the inlier correspondences cannot determine a similarity: the source or the
    target points are collinear or coincident (a rotation about their line is free), or the
    target points are coplanar while the source points are not (a solid fitted onto a plane:
    the fit is a projection, its scale meaningless), each to numerical precision. Both sets
    coplanar is a well-posed fit (one visible face) and is not degenerate.
    """
    if np.count_nonzero(inliers) < 3:
        return True
    flat = []
    for rows, mean in ((slice(9, 12), scorer.mu_t), (slice(12, 15), scorer.mu_s)):
        pts = scorer.feats[rows][:, inliers]
        spread = np.linalg.svd(pts - pts.mean(axis=1, keepdims=True), compute_uv=False)
        spread /= np.sqrt(pts.shape[1])
        tol = _FLAT_ULPS * max(float(np.abs(pts + mean[:, None]).max()), 1e-30)
        flat.append(spread <= tol)
    (t_line, t_plane), (s_line, s_plane) = (f[1:] for f in flat)
    return bool(t_line or s_line or (t_plane and not s_plane))


def _refit(scorers: list[_Scorer], inliers: list[np.ndarray]) -> list[Similarity]:
    """Umeyama's similarity of each set's inlier subset, in one batched SVD.

    Returns:
        One refit per set; scale NaN (and the identity) for an empty subset.
    """
    means = [sc.subset_means(mask) for sc, mask in zip(scorers, inliers, strict=True)]
    out = [Similarity(float("nan"), np.eye(3), np.zeros(3))] * len(means)
    keep = [j for j, m in enumerate(means) if m is not None]
    if not keep:
        return out
    cov, var_s, p_bar, q_bar = _moments(np.array([means[j] for j in keep]))
    mu_s = np.array([scorers[j].mu_s for j in keep]) + p_bar
    mu_t = np.array([scorers[j].mu_t for j in keep]) + q_bar
    scale, rotation, translation = _similarity_from_moments(cov, var_s, mu_s, mu_t)
    for k, j in enumerate(keep):
        out[j] = Similarity(float(scale[k]), rotation[k], translation[k])
    return out
