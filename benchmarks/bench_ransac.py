"""RANSAC-Umeyama ms per instance: spdpose's vectorised fit against the reference's loop.

Usage:

    .venv/bin/python benchmarks/bench_ransac.py [--points 1024] [--repeats 200]

Correspondences: ``--points`` NOCS points in the unit cube mapped by a known similarity (scale
0.2, 0.8 m away) with 2 mm noise, and a share of them replaced by outliers (0, 30, 50, 70 %), so
that the procedure stops after a few hypotheses (clean) or runs all 128 (70 %). Variants, all
with the reference's parameters (5-point samples, 128 hypotheses, 1/10 diameter, 99 %, refit):

- ``spdpose``: :func:`spdpose.align.ransac_umeyama` (Horn closed-form fits, one-product scoring)
- ``spdpose-svd-fits``: the same with the hypotheses fitted by the batched LAPACK SVD
- ``per-hypothesis loop``: the reference's sequential loop (one Umeyama SVD and one residual pass
  per hypothesis, early stop), as a plain numpy implementation would write it

Prints JSON on stdout: median and 10th/90th percentile ms per call, and the hypotheses used.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

import spdpose.align as align


def _problem(n: int, outliers: float, seed: int):
    rng = np.random.default_rng(seed)
    src = rng.uniform(-0.5, 0.5, size=(n, 3))
    q = rng.normal(size=4)
    rot = align._quaternion_matrix((q / np.linalg.norm(q))[None])[0]
    t = np.array([0.05, -0.02, 0.8])
    tgt = 0.2 * src @ rot.T + t + rng.normal(0, 0.002, size=(n, 3))
    k = int(outliers * n)
    tgt[:k] = rng.uniform(-0.15, 0.15, size=(k, 3)) + t
    return src, tgt


def per_hypothesis_loop(src, tgt, rng, max_hypotheses=128):
    """The reference procedure, one hypothesis at a time."""
    n = len(src)
    diameter = 2 * np.linalg.norm(src - src.mean(0), axis=1).max()
    best, best_inliers = 0.0, None
    for i in range(max_hypotheses):
        idx = rng.integers(0, n, size=5)
        fit = align.umeyama(src[idx], tgt[idx])
        inl = np.linalg.norm(tgt - fit.apply(src), axis=1) < fit.scale * diameter / 10
        ratio = inl.mean()
        if ratio > best:
            best, best_inliers = ratio, inl
        if 1 - (1 - best**5) ** i > 0.99:
            break
    return align.umeyama(src[best_inliers], tgt[best_inliers])


def _svd_fit(both):
    return align.umeyama_batch(both[..., :3], both[..., 3:])


def main() -> None:  # noqa: D103
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=200)
    args = parser.parse_args()
    horn = align._horn_fit
    variants = {
        "spdpose": lambda s, t, r: align.ransac_umeyama(s, t, r),
        "spdpose-svd-fits": None,
        "per-hypothesis loop": per_hypothesis_loop,
    }
    out = {"points": args.points, "repeats": args.repeats, "load_before": os.getloadavg(),
           "rows": []}
    for outliers in (0.0, 0.3, 0.5, 0.7):
        src, tgt = _problem(args.points, outliers, 0)
        used = align.ransac_umeyama(src, tgt, np.random.default_rng(0)).n_hypotheses
        times: dict[str, list[float]] = {k: [] for k in variants}
        for rep in range(args.repeats):  # interleaved, so that all see the same load
            for name, fn in variants.items():
                rng = np.random.default_rng(rep)
                if name == "spdpose-svd-fits":
                    align._horn_fit = _svd_fit
                    fn = variants["spdpose"]
                t = time.perf_counter()
                fn(src, tgt, rng)
                times[name].append(1e3 * (time.perf_counter() - t))
                align._horn_fit = horn
        row = {"outliers": outliers, "hypotheses_used": used}
        for name, ts in times.items():
            row[name] = {"median_ms": round(float(np.median(ts)), 3),
                         "p10_ms": round(float(np.percentile(ts, 10)), 3),
                         "p90_ms": round(float(np.percentile(ts, 90)), 3)}
        out["rows"].append(row)
    out["load_after"] = os.getloadavg()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
