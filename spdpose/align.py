"""Similarity transforms between NOCS coordinates and camera points: Umeyama and RANSAC.

Pure numpy, float64 inside. RANSAC follows the reference procedure of the SPD/NOCS evaluation
(5-point hypotheses, at most 128 of them, inlier threshold a tenth of the NOCS diameter scaled to
the camera, early stop at 99 % confidence, refit on the best inliers, failure below 10 % inliers),
but scores all hypotheses in one vectorised pass.

Speed (1024 correspondences, 128 hypotheses): the hypotheses' 3x3 fits use Horn's closed-form
quaternion solution (the largest eigenvector of a 4x4 symmetric matrix, from the singular values
by the trigonometric cubic formula, a Newton polish on the characteristic polynomial and the
adjugate) instead of one LAPACK SVD per hypothesis, with the SVD kept for the rare
ill-conditioned sample; scoring is one matrix product of per-point features with per-hypothesis
coefficients. Both give the reference's answers up to rounding (tested against the SVD and
against a plain per-hypothesis loop). The final refit is the SVD Umeyama of the best inliers, with
their means and covariance summed from the same features (one matrix-vector product); hypotheses
are scored in chunks of 16, 48 and 64 so that an early stop skips the rest.
"""

from __future__ import annotations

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
        success: False when the best hypothesis had fewer inliers than the minimum ratio or no
            hypothesis could be formed.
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
    # A reflection would fit better than any rotation: flip the weakest axis instead.
    flip = _det3(u) * _det3(vt) < 0.0
    d = d.copy()
    d[flip, -1] *= -1.0
    u = u.copy()
    u[flip, :, -1] *= -1.0
    rotation = u @ vt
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


_HORN = _horn_coefficients().reshape(9, 16)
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


def _quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """(B, 3, 3) rotations of (B, 4) unit quaternions (w, x, y, z)."""
    return ((q[:, :, None] * q[:, None, :]).reshape(-1, 16) @ _QUAT_TO_ROT).reshape(-1, 3, 3)


def umeyama_batch_fast(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, ...]:
    """:func:`umeyama_batch` without a LAPACK SVD per set: Horn's quaternion solution.

    The rotation maximising sum_k ct_k . R cs_k is the eigenvector of the largest eigenvalue of
    Horn's 4x4 matrix N, and that eigenvalue is Umeyama's trace(D S) (the singular values of the
    covariance, the smallest negated when its determinant is negative), so scale and rotation
    equal Umeyama's. The eigenvalue starts from the singular values (eigenvalues of the 3x3
    S^T S by the trigonometric formula), is polished by two Newton steps on N's characteristic
    polynomial, and the eigenvector is the largest column of adj(N - lambda I) (by
    Cayley-Hamilton). Sets whose eigenvalue is nearly repeated (product of the gaps below
    1e-2 |S|^3: the rotation is ill-determined, e.g. near-collinear samples) or whose vector
    fails ``|N q - lambda q| < 1e-10 |S|`` are fitted by :func:`umeyama_batch` instead.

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
    b, k = both.shape[:2]
    mu = np.full(k, 1.0 / k) @ both  # (B, 6); a matrix product beats a middle-axis sum
    c = both - mu[:, None, :]
    # (Contiguous operands: numpy's stacked matmul is several times slower on transposed views.)
    cov = np.ascontiguousarray(np.swapaxes(c, 1, 2)) @ c * (1.0 / k)  # (B, 6, 6)
    s = np.ascontiguousarray(cov[:, :3, 3:])  # source i, target j
    var_s = cov[:, 0, 0] + cov[:, 1, 1] + cov[:, 2, 2]
    n = (s.reshape(b, 9) @ _HORN).reshape(b, 4, 4)
    # Singular values of S from the eigenvalues of S^T S (trigonometric formula).
    a = np.ascontiguousarray(np.swapaxes(s, 1, 2)) @ s
    q = (a[:, 0, 0] + a[:, 1, 1] + a[:, 2, 2]) * (1.0 / 3.0)
    a_dev = a - q[:, None, None] * np.eye(3)
    p2_dev = (a_dev * a_dev).reshape(b, 9).sum(axis=1)
    p = np.sqrt(p2_dev * (1.0 / 6.0))
    r = np.clip(_det3(a_dev) / (2.0 * p**3), -1.0, 1.0)
    r[~(p > 0)] = 0.0
    phi = np.arccos(r) * (1.0 / 3.0)
    e1 = q + 2.0 * p * np.cos(phi)
    e3 = q + 2.0 * p * np.cos(phi + 2.0 * np.pi / 3.0)
    sig = np.sqrt(np.maximum(np.stack([e1, 3.0 * q - e1 - e3, e3]), 0.0))
    lam = sig[0] + sig[1] + np.copysign(sig[2], _det3(s))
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
    norms = (adj * adj).sum(axis=1)
    col = np.argmax(norms, axis=1)
    rows = np.arange(b)
    best = np.sqrt(norms[rows, col])
    quat = adj[rows, :, col] / best[:, None]
    rotation = _quaternion_matrix(quat)
    scale = np.where(var_s > 1e-18, lam / var_s, np.nan)
    size = np.sqrt(0.25 * p2)  # |S|_F (p2 = 4 |S|_F^2)
    condition = best / size**3
    # The eigenvalue is only trusted when its vector satisfies N q = lambda q: the
    # trigonometric start can miss a nearly repeated root, and Newton then wanders.
    res = np.einsum("bij,bj->bi", n, quat) - lam[:, None] * quat
    residual = np.sqrt((res * res).sum(axis=1)) / size
    translation = mu[:, 3:] - scale[:, None] * np.einsum("bij,bj->bi", rotation, mu[:, :3])
    trusted = (condition > _MIN_CONDITION) & (residual < 1e-10)
    redo = np.flatnonzero(~trusted & (var_s > 1e-18))
    if redo.size:
        scale[redo], rotation[redo], translation[redo] = umeyama_batch(both[redo, :, :3],
                                                                       both[redo, :, 3:])
    return scale, rotation, translation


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
        #: 2 x the largest distance of a source point from the source centroid.
        self.diameter = 2.0 * float(np.sqrt(feats[16].max()))

    def refit(self, inliers: np.ndarray) -> Similarity:
        """Umeyama's similarity of the inlier subset, from the features' moments.

        Sums over the subset of the centred features give its means, cross-covariance and
        source variance in one matrix-vector product (the SVD of the 3x3 cross-covariance
        follows :func:`umeyama_batch`).
        """
        k = float(np.count_nonzero(inliers))
        if k < 1:
            return Similarity(float("nan"), np.eye(3), np.zeros(3))
        sums = self.feats @ inliers.astype(np.float64) * (1.0 / k)
        q_bar, p_bar = sums[9:12], sums[12:15]
        cov = sums[:9].reshape(3, 3) - np.outer(q_bar, p_bar)
        var_s = sums[16] - p_bar @ p_bar
        scale, rotation, translation = _similarity_from_moments(
            cov[None], np.array([var_s]), (self.mu_s + p_bar)[None], (self.mu_t + q_bar)[None])
        return Similarity(float(scale[0]), rotation[0], translation[0])

    def inliers(self, scale, rotation, translation, threshold) -> np.ndarray:
        """(H, N) bool, as :func:`_inliers`."""
        return self.test(*self.coefficients(scale, rotation, translation, threshold))

    def coefficients(self, scale, rotation, translation, threshold) -> tuple[np.ndarray, ...]:
        """(H, 17) coefficients and (H,) limits of H hypotheses for :meth:`test`.

        Computed for all hypotheses at once: per chunk, these small-array operations would cost
        as much as the product they prepare.
        """
        g = scale[:, None, None] * rotation
        e = translation + np.einsum("hij,j->hi", g, self.mu_s) - self.mu_t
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

    Args:
        source: (N, 3) NOCS coordinates (NOCS units).
        target: (N, 3) camera-frame points (m).
        rng: the random generator (pass a seeded one for reproducible fits).

    Returns:
        A :class:`RansacResult`; on failure its transform is the identity.
    """
    src = np.asarray(source, dtype=np.float64).reshape(-1, 3)
    tgt = np.asarray(target, dtype=np.float64).reshape(-1, 3)
    if src.shape != tgt.shape:
        raise ValueError(f"source {src.shape} and target {tgt.shape} must have the same shape")
    n = src.shape[0]
    if n >= 3 and np.isfinite(src).all() and np.isfinite(tgt).all():
        finite = None
    else:
        finite = np.isfinite(src).all(axis=1) & np.isfinite(tgt).all(axis=1)
    if finite is not None:
        # Non-finite correspondences carry no information; fitting continues without them.
        if finite.sum() < 3:
            return RansacResult(Similarity.identity(), False, 0.0, np.zeros(n, bool), 0)
        sub = ransac_umeyama(
            src[finite], tgt[finite], rng, max_hypotheses=max_hypotheses,
            sample_size=sample_size, threshold_ratio=threshold_ratio, confidence=confidence,
            min_inlier_ratio=min_inlier_ratio,
        )
        inliers = np.zeros(n, bool)
        inliers[finite] = sub.inliers
        return RansacResult(sub.transform, sub.success, sub.inlier_ratio * finite.sum() / n,
                            inliers, sub.n_hypotheses)

    with np.errstate(divide="ignore", invalid="ignore"):
        return _ransac(src, tgt, rng, max_hypotheses, sample_size, threshold_ratio, confidence,
                       min_inlier_ratio)


def _ransac(src, tgt, rng, max_hypotheses, sample_size, threshold_ratio, confidence,
            min_inlier_ratio) -> RansacResult:
    """:func:`ransac_umeyama` of finite (N, 3) float64 sets, N >= 3."""
    n = src.shape[0]
    scorer = _Scorer(src, tgt)
    diameter = scorer.diameter
    # All hypotheses are drawn and fitted up front (the result does not depend on chunking).
    idx = rng.integers(0, n, size=(max_hypotheses, sample_size))
    scale, rotation, translation = _horn_fit(np.concatenate([src, tgt], axis=1)[idx])
    ok = np.isfinite(scale) & (scale > 0)
    threshold = np.where(ok, scale * threshold_ratio * diameter, 0.0)
    coef, limit = scorer.coefficients(scale, rotation, translation, threshold)
    # Score in chunks (most fits stop within the first few hypotheses; bounded memory for large
    # N) and stop at the chunk in which the sequential loop would have stopped.
    cap = int(max(1, 2_000_000 // n))
    bounds = [0]
    for step in _CHUNKS:
        bounds.append(min(bounds[-1] + min(step, cap), max_hypotheses))
        if bounds[-1] == max_hypotheses:
            break
    while bounds[-1] < max_hypotheses:
        bounds.append(min(bounds[-1] + cap, max_hypotheses))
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
    best_ratio = float(ratios[best])
    chunk = int(np.searchsorted(bounds, best, side="right")) - 1
    inliers = masks[chunk][best - bounds[chunk]]
    if best_ratio < min_inlier_ratio or best_ratio == 0.0:
        return RansacResult(Similarity.identity(), False, best_ratio, inliers, n_used)
    fit = scorer.refit(inliers)
    if not np.isfinite(fit.scale) or fit.scale <= 0:
        return RansacResult(Similarity.identity(), False, best_ratio, inliers, n_used)
    return RansacResult(fit, True, best_ratio, inliers, n_used)
