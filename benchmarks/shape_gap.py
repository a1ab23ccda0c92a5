"""Proportions of the procedural shapes against real objects: per category, the NOCS extents
(x, y, z; box diagonal 1) of the procedural family, of the official shape prior, and of the
real REAL275 objects with ground truth, with the ratios that tell the shapes apart.

    python benchmarks/shape_gap.py [--models 100] [--seed 0] [--shared ../shared/data]

The official prior (``priors/mean_points_emb.npy``, the mean shape of the reference's CAMERA25
training models) and the real frame's labels (``real/real275-scene5-0001/0001_label.pkl``,
``size``) are read in place; either is left out when absent. A family whose proportions differ
from both (e.g. a z/x ratio on the other side of 1) teaches the network a shape it will not see
on real frames.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from spdpose.categories import CATEGORIES, category_of
from spdpose.io.safe_pickle import load_pickle
from spdpose.synth.collection import shape_rng
from spdpose.synth.shapes import make_shape


def extents_of_family(category: str, models: int, seed: int) -> np.ndarray:
    """(models, 3) NOCS extents of procedural models (a coarse mesh is enough for extents)."""
    return np.array([make_shape(category, shape_rng(seed, category, i), f"m{i}", segments=16)
                     .nocs_extent for i in range(models)])


def _row(extent: np.ndarray) -> str:
    x, y, z = (float(v) for v in extent)
    return f"{x:.2f} {y:.2f} {z:.2f} | {y / x:.2f} | {z / x:.2f}"


def main() -> None:  # noqa: D103
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--shared", type=Path, default=Path("../shared/data"))
    args = parser.parse_args()
    prior_path = args.shared / "priors" / "mean_points_emb.npy"
    priors = np.load(prior_path) if prior_path.is_file() else None
    label_path = args.shared / "real" / "real275-scene5-0001" / "0001_label.pkl"
    label = load_pickle(label_path) if label_path.is_file() else None
    print("| category | source | extent x y z | y/x | z/x |")
    print("|---|---|---|---|---|")
    for k, category in enumerate(CATEGORIES):
        family = extents_of_family(category, args.models, args.seed)
        lo, mid, hi = np.percentile(family, [10, 50, 90], axis=0)
        print(f"| {category} | procedural, median of {args.models} | {_row(mid)} |")
        print(f"| {category} | procedural, 10th-90th percentile | "
              f"{' '.join(f'{a:.2f}-{b:.2f}' for a, b in zip(lo, hi, strict=True))} | "
              f"{np.percentile(family[:, 1] / family[:, 0], 10):.2f}-"
              f"{np.percentile(family[:, 1] / family[:, 0], 90):.2f} | "
              f"{np.percentile(family[:, 2] / family[:, 0], 10):.2f}-"
              f"{np.percentile(family[:, 2] / family[:, 0], 90):.2f} |")
        if priors is not None:
            points = priors[k]
            print(f"| {category} | official prior | {_row(points.max(0) - points.min(0))} |")
        if label is not None:
            for cid, size in zip(label["class_ids"], label["size"], strict=True):
                if category_of(int(cid)) == category:
                    print(f"| {category} | real, scene5-0001 | {_row(np.asarray(size))} |")


if __name__ == "__main__":
    main()
