"""Similarity transforms between NOCS coordinates and camera points: Umeyama and RANSAC.

Pure numpy, float64 inside. RANSAC follows the reference procedure of the SPD/NOCS evaluation
(5-point hypotheses, at most 128 of them, inlier threshold a tenth of the NOCS diameter scaled to
the camera, early stop at 99 % confidence, refit on the best inliers, failure below 10 % inliers),
but scores all hypotheses in one vectorised pass.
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
    cov = np.einsum("bki,bkj->bij", ct, cs) / k
    u, d, vt = np.linalg.svd(cov)
    # A reflection would fit better than any rotation: flip the weakest axis instead.
    flip = np.linalg.det(u) * np.linalg.det(vt) < 0.0
    d = d.copy()
    d[flip, -1] *= -1.0
    u = u.copy()
    u[flip, :, -1] *= -1.0
    rotation = u @ vt
    var_s = (cs**2).sum(axis=(1, 2)) / k
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(var_s > 1e-18, d.sum(axis=1) / var_s, np.nan)
    translation = mu_t - scale[:, None] * np.einsum("bij,bj->bi", rotation, mu_s)
    return scale, rotation, translation


def umeyama(source: np.ndarray, target: np.ndarray) -> Similarity:
    """Least-squares similarity ``target ~ s R source + t`` for (N, 3) correspondences, N >= 3."""
    scale, rotation, translation = umeyama_batch(source[None], target[None])
    return Similarity(float(scale[0]), rotation[0], translation[0])


def _inliers(scale, rotation, translation, threshold, src_t, tgt_t) -> np.ndarray:
    """(H, N) bool: residual of each point under each hypothesis below its threshold.

    Args:
        src_t, tgt_t: (3, N) transposed points (matrix products beat einsum here by 30x).
    """
    pred = (scale[:, None, None] * rotation) @ src_t
    pred += translation[:, :, None]
    return np.linalg.norm(tgt_t[None] - pred, axis=1) < threshold[:, None]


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
    finite = np.isfinite(src).all(axis=1) & np.isfinite(tgt).all(axis=1)
    if n < 3 or not finite.all():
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

    diameter = 2.0 * np.linalg.norm(src - src.mean(axis=0), axis=1).max()
    # All hypotheses are drawn up front so that the result does not depend on the chunking.
    idx = rng.integers(0, n, size=(max_hypotheses, sample_size))
    scale = np.full(max_hypotheses, np.nan)
    rotation = np.zeros((max_hypotheses, 3, 3))
    translation = np.zeros((max_hypotheses, 3))
    threshold = np.zeros(max_hypotheses)
    # Fit and score hypotheses in chunks (bounded memory for large N; most fits stop early) and
    # stop at the chunk in which the sequential loop would have stopped.
    chunk = int(max(1, min(16, 2_000_000 // (3 * n))))
    src_t, tgt_t = np.ascontiguousarray(src.T), np.ascontiguousarray(tgt.T)
    ratios = np.zeros(max_hypotheses)
    n_used = max_hypotheses
    best_prev = 0.0
    for start in range(0, max_hypotheses, chunk):
        stop = min(start + chunk, max_hypotheses)
        sl = slice(start, stop)
        scale[sl], rotation[sl], translation[sl] = umeyama_batch(src[idx[sl]], tgt[idx[sl]])
        ok = np.isfinite(scale[sl]) & (scale[sl] > 0)
        threshold[sl] = np.where(ok, scale[sl] * threshold_ratio * diameter, 0.0)
        ratios[sl] = _inliers(scale[sl], rotation[sl], translation[sl], threshold[sl], src_t,
                              tgt_t).sum(axis=1) / n
        best_so_far = np.maximum(np.maximum.accumulate(ratios[start:stop]), best_prev)
        best_prev = float(best_so_far[-1])
        i = np.arange(start, stop)
        done = (1.0 - (1.0 - best_so_far**sample_size) ** i) > confidence
        if done.any():
            n_used = start + int(np.argmax(done)) + 1
            break
    best = int(np.argmax(ratios[:n_used]))
    best_ratio = float(ratios[best])
    sl = slice(best, best + 1)
    inliers = _inliers(scale[sl], rotation[sl], translation[sl], threshold[sl], src_t, tgt_t)[0]
    if best_ratio < min_inlier_ratio or best_ratio == 0.0:
        return RansacResult(Similarity.identity(), False, best_ratio, inliers, n_used)
    fit = umeyama(src[inliers], tgt[inliers])
    if not np.isfinite(fit.scale) or fit.scale <= 0:
        return RansacResult(Similarity.identity(), False, best_ratio, inliers, n_used)
    return RansacResult(fit, True, best_ratio, inliers, n_used)
