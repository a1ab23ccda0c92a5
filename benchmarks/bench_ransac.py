"""RANSAC-Umeyama ms per instance: spdpose's vectorised fit against the reference's loop.

Usage:

    .venv/bin/python benchmarks/bench_ransac.py [--points 1024] [--repeats 200]
        [--compare OLD_ALIGN.py] [--model-frames N]

Correspondences: ``--points`` NOCS points in the unit cube mapped by a known similarity (scale
0.2, 0.8 m away) with 2 mm noise, and a share of them replaced by outliers (0, 30, 50, 70 %), so
that the procedure stops after a few hypotheses (clean) or runs all 128 (70 %). Variants, all
with the reference's parameters (5-point samples, 128 hypotheses, 1/10 diameter, 99 %, refit):

- ``spdpose``: :func:`spdpose.geometry.align.ransac_umeyama` (Horn closed-form fits, one-product scoring)
- ``spdpose-svd-fits``: the same with the hypotheses fitted by the batched LAPACK SVD of
  their points
- ``per-hypothesis loop``: the reference's sequential loop (one Umeyama SVD and one residual pass
  per hypothesis, early stop), as a plain numpy implementation would write it
- ``compare`` (with ``--compare FILE``): ``ransac_umeyama`` of another version of
  ``spdpose/geometry/align.py``, e.g.
  ``git show REV:spdpose/geometry/align.py > /tmp/align_rev.py``, for an A/B of a change measured side by side

``--model-frames N`` adds a row of real correspondence sets: the RANSAC inputs of ``spdpose
batch`` with the bundled models (segmenter and DeformNet) on N synthetic frames (seed 0, 4
objects each), each set timed once per repeat; its figures are medians over all calls. The
answers of ``compare`` are checked against ``spdpose`` on every set (the largest sRT difference
and whether the inliers agree).

``--in-pipeline N`` times the fits where ``spdpose bench`` does, right after each frame's
network run on caches it has just cooled: ``spdpose bench``'s path (the bundled models, N
synthetic frames, seed 0, 4 objects) with each frame's fitting call replaced by both variants on
the same inputs and the same generator state, in alternating order; the variant run first sees
the pipeline's cold state, the second a warm one. The variants are ``spdpose, one call per
frame`` and ``compare, one call per instance`` (with ``--compare``) or ``spdpose, one call per
instance``; the answers of the two are checked against each other.

Prints JSON on stdout: median and 10th/90th percentile ms per call, and the hypotheses used.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import spdpose.geometry.align as align
from spdpose.geometry.rotations import quaternion_to_matrix


def _problem(n: int, outliers: float, seed: int):
    rng = np.random.default_rng(seed)
    src = rng.uniform(-0.5, 0.5, size=(n, 3))
    q = rng.normal(size=4)
    rot = quaternion_to_matrix(q)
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


_HORN = align._horn_from_moments


def _svd_fits(cov, var_s, mu_s, mu_t):
    """The closed form with every hypothesis marked for the SVD refit of its points."""
    scale, rotation, translation, _ = _HORN(cov, var_s, mu_s, mu_t)
    return scale, rotation, translation, np.arange(len(scale))


def _load_align(path: Path):
    """``ransac_umeyama`` of another copy of spdpose/geometry/align.py (a module of its own)."""
    spec = importlib.util.spec_from_file_location("align_compare", path)
    try:
        if spec is None or spec.loader is None:
            raise ImportError("not a Python file")
        module = importlib.util.module_from_spec(spec)
        sys.modules["align_compare"] = module  # dataclasses look their module up there
        spec.loader.exec_module(module)
        return module.ransac_umeyama
    except Exception as exc:  # any failure to load it is the file's problem
        print(f"error: --compare {path}: {type(exc).__name__}: {exc}"[:200], file=sys.stderr)
        raise SystemExit(2) from None


def model_correspondences(frames: int) -> list[list[tuple[np.ndarray, np.ndarray]]]:
    """The (NOCS, camera points) sets that ``spdpose batch`` with the bundled models fits,
    grouped by frame."""
    import spdpose.pipeline.predictor as pipeline
    from spdpose.bench import default_model_paths
    from spdpose.cli import build_app
    from spdpose.synth.generate import synth_frames

    model, segmenter = default_model_paths()
    groups = []
    fit = pipeline.ransac_umeyama_many

    def record(pairs, rng, **kw):
        groups.append([(np.array(src, np.float64), np.array(tgt, np.float64))
                       for src, tgt in pairs])
        return fit(pairs, rng, **kw)

    with tempfile.TemporaryDirectory() as tmp:
        synth_frames(Path(tmp) / "frames", frames, seed=0, objects=4)
        pipeline.ransac_umeyama_many = record
        try:
            build_app()(["batch", f"{tmp}/frames", "-o", f"{tmp}/out", "-m", str(model),
                         "--segmenter", str(segmenter), "--no-ply", "-q"], standalone_mode=False)
        finally:
            pipeline.ransac_umeyama_many = fit
    return [g for g in groups if g]


def _time_frames(variants: dict, groups: list, repeats: int) -> dict[str, list[float]]:
    """ms per instance of fitting each frame's sets, by one call per frame or one per set."""
    times: dict[str, list[float]] = {k: [] for k in variants}
    for rep in range(repeats):
        for k, pairs in enumerate(groups):
            order = list(variants.items())
            if (rep + k) % 2:
                order.reverse()
            for name, fn in order:
                rng = np.random.default_rng(rep * len(groups) + k)
                t = time.perf_counter()
                fn(pairs, rng)
                times[name].append(1e3 * (time.perf_counter() - t) / len(pairs))
    return times


def _one_call_per_set(fit):
    return lambda pairs, rng: [fit(src, tgt, rng) for src, tgt in pairs]


def _summary(ts: list[float]) -> dict:
    return {"median_ms": round(float(np.median(ts)), 3),
            "p10_ms": round(float(np.percentile(ts, 10)), 3),
            "p90_ms": round(float(np.percentile(ts, 90)), 3)}


def _time_row(variants: dict, sets: list, repeats: int) -> dict[str, list[float]]:
    times: dict[str, list[float]] = {k: [] for k in variants}
    for rep in range(repeats):  # interleaved, so that all see the same load
        for k, (src, tgt) in enumerate(sets):
            order = list(variants.items())
            if (rep + k) % 2:
                order.reverse()
            for name, fn in order:
                rng = np.random.default_rng(rep * len(sets) + k)
                if name == "spdpose-svd-fits":
                    align._horn_from_moments = _svd_fits
                    fn = variants["spdpose"]
                t = time.perf_counter()
                fn(src, tgt, rng)
                times[name].append(1e3 * (time.perf_counter() - t))
                align._horn_from_moments = _HORN
    return times


def _answers_agree(result_pairs) -> dict:
    """The largest sRT difference, and whether inliers and hypothesis counts all agree, over
    (result, result) pairs of two variants."""
    worst, same = 0.0, True
    for a, b in result_pairs:
        worst = max(worst, float(np.abs(a.transform.matrix - b.transform.matrix).max()))
        same = same and bool((a.inliers == b.inliers).all()) and a.n_hypotheses == b.n_hypotheses
    return {"max_abs_srt_difference": worst, "same_inliers_and_hypotheses": same}


def _agreement(other, sets: list) -> dict:
    return _answers_agree((align.ransac_umeyama(src, tgt, np.random.default_rng(k)),
                           other(src, tgt, np.random.default_rng(k)))
                          for k, (src, tgt) in enumerate(sets))


def in_pipeline(frames: int, other) -> dict:
    """Both variants on each frame's sets inside ``spdpose bench``'s run (see the module doc)."""
    import spdpose.pipeline.predictor as pipeline
    from spdpose.bench import BenchOptions, default_model_paths, run_bench

    many = pipeline.ransac_umeyama_many
    each = _one_call_per_set(other or align.ransac_umeyama)
    names = ("spdpose, one call per frame",
             "compare, one call per instance" if other else "spdpose, one call per instance")
    first: dict[str, list[float]] = {n: [] for n in names}
    second: dict[str, list[float]] = {n: [] for n in names}
    sizes: list[int] = []  # sets per frame, in call order
    compared = []  # (one call per frame, one call per set) result pairs

    def both(pairs, rng, **kw):
        start = rng.bit_generator.state
        order = (0, 1) if len(sizes) % 2 == 0 else (1, 0)
        sizes.append(len(pairs))
        answers = {}
        for rank, which in enumerate(order):
            rng.bit_generator.state = start
            t = time.perf_counter()
            answers[which] = (many(pairs, rng, **kw) if which == 0 else each(pairs, rng))
            dt = 1e3 * (time.perf_counter() - t) / max(1, len(pairs))
            (first if rank == 0 else second)[names[which]].append(dt)
            if which == 0:
                end = rng.bit_generator.state
        rng.bit_generator.state = end
        compared.extend(zip(answers[0], answers[1], strict=True))
        return answers[0]

    model, segmenter = default_model_paths()
    pipeline.ransac_umeyama_many = both
    try:
        run_bench([model], BenchOptions(frames=frames, objects=4, segmenter=segmenter),
                  progress=lambda *a: None)
    finally:
        pipeline.ransac_umeyama_many = many
    return {"outliers": "inside spdpose bench, ms per instance of a frame's fits",
            "frames": len(sizes), "sets": sum(sizes),
            "run_first": {n: _summary(v) for n, v in first.items()},
            "run_second": {n: _summary(v) for n, v in second.items()},
            "answers": _answers_agree(compared)}


def _frame_agreement(groups: list) -> dict:
    """One call per frame against one call per set with the same generator."""
    compared = []
    for k, pairs in enumerate(groups):
        each = _one_call_per_set(align.ransac_umeyama)(pairs, np.random.default_rng(k))
        compared.extend(zip(align.ransac_umeyama_many(pairs, np.random.default_rng(k)), each,
                            strict=True))
    return _answers_agree(compared)


def main() -> None:  # noqa: D103
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1024)
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--compare", type=Path, help="another spdpose/geometry/align.py to time beside")
    parser.add_argument("--in-pipeline", type=int, default=0,
                        help="add a row timed inside spdpose bench's run on N frames")
    parser.add_argument("--model-frames", type=int, default=0,
                        help="add a row of the bundled models' correspondences on N frames")
    args = parser.parse_args()
    variants = {
        "spdpose": lambda s, t, r: align.ransac_umeyama(s, t, r),
        "spdpose-svd-fits": None,
        "per-hypothesis loop": per_hypothesis_loop,
    }
    other = None
    if args.compare is not None:
        if not args.compare.is_file():
            parser.error(f"--compare {args.compare}: no such file")
        other = _load_align(args.compare)
        variants["compare"] = other
    out = {"points": args.points, "repeats": args.repeats, "compare": str(args.compare or ""),
           "load_before": os.getloadavg(), "rows": []}
    for outliers in (0.0, 0.3, 0.5, 0.7):
        src, tgt = _problem(args.points, outliers, 0)
        used = align.ransac_umeyama(src, tgt, np.random.default_rng(0)).n_hypotheses
        times = _time_row(variants, [(src, tgt)], args.repeats)
        row = {"outliers": outliers, "hypotheses_used": used}
        row.update({name: _summary(ts) for name, ts in times.items()})
        if other is not None:
            row["compare_answers"] = _agreement(other, [(src, tgt)])
        out["rows"].append(row)
    if args.model_frames > 0:
        groups = model_correspondences(args.model_frames)
        sets = [pair for pairs in groups for pair in pairs]
        used = [align.ransac_umeyama(s, t, np.random.default_rng(k)).n_hypotheses
                for k, (s, t) in enumerate(sets)]
        times = _time_row(variants, sets, max(1, args.repeats // max(1, len(sets))))
        row = {"outliers": "bundled models", "frames": args.model_frames, "sets": len(sets),
               "points_median": float(np.median([len(s) for s, _ in sets])),
               "hypotheses_used": float(np.median(used)),
               "share_using_all_hypotheses": round(float(np.mean(np.array(used) == 128)), 3)}
        row.update({name: _summary(ts) for name, ts in times.items()})
        if other is not None:
            row["compare_answers"] = _agreement(other, sets)
        out["rows"].append(row)
        per_frame = {"spdpose, one call per frame": align.ransac_umeyama_many,
                     "spdpose, one call per instance": _one_call_per_set(align.ransac_umeyama)}
        if other is not None:
            per_frame["compare, one call per instance"] = _one_call_per_set(other)
        times = _time_frames(per_frame, groups, max(1, args.repeats // max(1, len(groups))))
        row = {"outliers": "bundled models, ms per instance of a frame's fits",
               "frames": len(groups), "sets": len(sets)}
        row.update({name: _summary(ts) for name, ts in times.items()})
        row["one_call_answers"] = _frame_agreement(groups)
        out["rows"].append(row)
    if args.in_pipeline > 0:
        out["rows"].append(in_pipeline(args.in_pipeline, other))
    out["load_after"] = os.getloadavg()
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
