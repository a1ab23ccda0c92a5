"""Shape-variety statistics of a model collection: spread of NOCS extents, pairwise Chamfer.

The Chamfer distance used here is the mean nearest-neighbour distance, symmetrised:
``CD(A, B) = (mean_a min_b |a - b| + mean_b min_a |a - b|) / 2``, in NOCS units, on points drawn
uniformly on the surfaces. The "floor" is the same quantity between two independent samplings of
one model: the value a collection of identical shapes would show.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d


@dataclass(frozen=True)
class CategoryVariety:
    """Variety of one category's models.

    Attributes:
        category: the category.
        n_models: models compared.
        extent_mean, extent_std, extent_min, extent_max: (3,) statistics of the NOCS extents
            (x, y, z; NOCS units, each box diagonal 1).
        chamfer_median, chamfer_p10, chamfer_p90, chamfer_max: pairwise Chamfer distances
            between different models, NOCS units.
        chamfer_floor: median Chamfer distance between two samplings of the same model.
        n_pairs: pairs compared.
    """

    category: str
    n_models: int
    extent_mean: np.ndarray
    extent_std: np.ndarray
    extent_min: np.ndarray
    extent_max: np.ndarray
    chamfer_median: float
    chamfer_p10: float
    chamfer_p90: float
    chamfer_max: float
    chamfer_floor: float
    n_pairs: int

    def to_dict(self) -> dict:
        """Plain dict for JSON."""
        return {
            "category": self.category,
            "n_models": self.n_models,
            "extent_mean": self.extent_mean.tolist(),
            "extent_std": self.extent_std.tolist(),
            "extent_min": self.extent_min.tolist(),
            "extent_max": self.extent_max.tolist(),
            "chamfer_median": self.chamfer_median,
            "chamfer_p10": self.chamfer_p10,
            "chamfer_p90": self.chamfer_p90,
            "chamfer_max": self.chamfer_max,
            "chamfer_floor": self.chamfer_floor,
            "n_pairs": self.n_pairs,
        }


def _cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, np.float64)))


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric mean nearest-neighbour distance between point sets (N, 3) and (M, 3)."""
    ca, cb = _cloud(a), _cloud(b)
    return _chamfer_clouds(ca, cb)


def _chamfer_clouds(ca: o3d.geometry.PointCloud, cb: o3d.geometry.PointCloud) -> float:
    d_ab = np.asarray(ca.compute_point_cloud_distance(cb)).mean()
    d_ba = np.asarray(cb.compute_point_cloud_distance(ca)).mean()
    return float(0.5 * (d_ab + d_ba))


def category_variety(category: str, extents: np.ndarray, points: np.ndarray,
                     resampled: np.ndarray | None = None, max_pairs: int = 2000,
                     rng: np.random.Generator | None = None) -> CategoryVariety:
    """Variety statistics of one category.

    Args:
        category: the category name.
        extents: (N, 3) NOCS extents of the models.
        points: (N, P, 3) surface points per model, NOCS units.
        resampled: optional (N, P, 3) second, independent sampling of the same models (for the
            floor); None: the floor is reported as NaN.
        max_pairs: compare at most this many model pairs (a random subset beyond).
        rng: random generator for the pair subset (default: seeded with 0).
    """
    n = extents.shape[0]
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
    if len(pairs) > max_pairs:
        rng = rng or np.random.default_rng(0)
        pick = rng.choice(len(pairs), size=max_pairs, replace=False)
        pairs = [pairs[k] for k in np.sort(pick)]
    clouds = [_cloud(p) for p in points]
    cds = np.array([_chamfer_clouds(clouds[i], clouds[j]) for i, j in pairs]) if pairs else (
        np.array([np.nan]))
    floor = float("nan")
    if resampled is not None:
        floor = float(np.median([_chamfer_clouds(clouds[i], _cloud(resampled[i]))
                                 for i in range(n)]))
    return CategoryVariety(
        category, n, extents.mean(axis=0), extents.std(axis=0), extents.min(axis=0),
        extents.max(axis=0), float(np.median(cds)), float(np.percentile(cds, 10)),
        float(np.percentile(cds, 90)), float(np.max(cds)), floor, len(pairs),
    )
