"""The shape collection (``spdpose synth shapes``): models and surface points per category.

Layout of the output folder::

    shapes.json               index: every model (category, id, mesh path, NOCS extent, the
                              family's parameters) and the variety statistics
    <category>/<model>.ply    the mesh, NOCS units (binary PLY)
    <category>/points.npy     (N, P, 3) float32 surface points of the N models, in index order
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spdpose.categories import CATEGORIES, class_id
from spdpose.synth.mesh import sample_surface
from spdpose.synth.shapes import make_shape
from spdpose.synth.variety import CategoryVariety, category_variety
from spdpose.synth.writer import GENERATOR_VERSION, write_json, write_ply

#: The index document's format tag.
SHAPES_FORMAT = "spdpose-synth-shapes/1"


@dataclass(frozen=True)
class CollectionSummary:
    """Outcome of :func:`generate_collection`.

    Attributes:
        models: models written per category.
        variety: statistics per category.
        seconds: wall time.
        index_path: the ``shapes.json`` written.
    """

    models: dict[str, int]
    variety: dict[str, CategoryVariety]
    seconds: float
    index_path: Path


def shape_rng(seed: int, category: str, index: int) -> np.random.Generator:
    """Random generator of model ``index`` of a category in a collection with ``seed``."""
    return np.random.default_rng([int(seed), CATEGORIES.index(category) + 1, int(index)])


def generate_collection(out: Path, per_category: int, seed: int, points: int = 2048,
                        categories: tuple[str, ...] = CATEGORIES, segments: int = 64,
                        variety_points: int = 2048,
                        progress: Callable[[str, int], None] | None = None
                        ) -> CollectionSummary:
    """Generate ``per_category`` models of each category into ``out``.

    Args:
        out: output folder (created).
        per_category: models per category.
        seed: the collection's seed.
        points: surface points per model in ``points.npy``.
        categories: which categories.
        segments: ring resolution of the meshes.
        variety_points: points per model used for the Chamfer statistics.
        progress: called with (category, models done so far in it) after each model.

    Returns:
        A :class:`CollectionSummary`.
    """
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    models, variety, counts = [], {}, {}
    for cat in categories:
        folder = out / cat
        folder.mkdir(exist_ok=True)
        pts, pts_a, pts_b, extents = [], [], [], []
        for i in range(per_category):
            rng = shape_rng(seed, cat, i)
            shape = make_shape(cat, rng, f"{cat}-{seed}-{i:04d}", segments)
            write_ply(folder / f"{shape.model_id}.ply", shape.mesh)
            pts.append(sample_surface(shape.mesh, points, rng))
            pts_a.append(sample_surface(shape.mesh, variety_points, rng))
            pts_b.append(sample_surface(shape.mesh, variety_points, rng))
            extents.append(shape.nocs_extent)
            models.append({
                "category": cat,
                "class_id": class_id(cat),
                "model_id": shape.model_id,
                "mesh": f"{cat}/{shape.model_id}.ply",
                "points_row": i,
                "nocs_extent": shape.nocs_extent,
                "nocs_center": shape.nocs_center,
                "n_vertices": int(shape.mesh.vertices.shape[0]),
                "n_triangles": shape.mesh.n_triangles,
                "params": shape.params,
            })
            if progress is not None:
                progress(cat, i + 1)
        np.save(folder / "points.npy", np.asarray(pts, np.float32), allow_pickle=False)
        counts[cat] = per_category
        if per_category >= 2:
            variety[cat] = category_variety(cat, np.asarray(extents), np.asarray(pts_a),
                                            np.asarray(pts_b))
    index = out / "shapes.json"
    write_json(index, {
        "format": SHAPES_FORMAT,
        "generator": "spdpose.synth",
        "generator_version": GENERATOR_VERSION,
        "seed": seed,
        "per_category": per_category,
        "points": points,
        "chamfer": "symmetric mean nearest-neighbour distance, NOCS units, "
                   f"{variety_points} surface points per model",
        "variety": {k: v.to_dict() for k, v in variety.items()},
        "models": models,
    })
    return CollectionSummary(counts, variety, time.perf_counter() - t0, index)
