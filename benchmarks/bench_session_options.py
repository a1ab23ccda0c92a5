"""onnxruntime session options for DeformNet: which settings make the network fastest here.

Usage:

    .venv/bin/python benchmarks/bench_session_options.py --model FILE.onnx [--batch 4] [--runs 5]

Each variant is one ``onnxruntime.InferenceSession`` of the same file, timed on the same random
inputs (``spdpose.train.export.random_inputs``), variants interleaved in rounds so that all see
the same load: graph optimisation level, intra-op threads, spinning of idle threads, the memory
pattern planner and the CPU arena. Prints JSON on stdout: median ms per instance of each variant
and, per variant, the time of a numpy step run right after the network (the assignment product
that ``DeformNetSession.run`` does, then a small matrix product like RANSAC's, on one BLAS thread
as in spdpose), to show whether spinning onnxruntime threads slow the numpy work that follows.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np


def _session(path: Path, *, level: str = "all", threads: int = 0, spinning: bool = False,
             mem_pattern: bool = True, arena: bool = True):
    import onnxruntime as ort

    o = ort.SessionOptions()
    o.graph_optimization_level = {
        "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
        "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
        "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL}[level]
    o.intra_op_num_threads = threads
    o.inter_op_num_threads = 1
    o.enable_mem_pattern = mem_pattern
    o.enable_cpu_mem_arena = arena
    o.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    o.log_severity_level = 3
    return ort.InferenceSession(str(path), o, providers=["CPUExecutionProvider"])


def main() -> None:  # noqa: D103
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--threads", type=int, default=0,
                        help="intra-op threads of every variant but the thread-count one (0: all "
                        "cores, onnxruntime's default)")
    args = parser.parse_args()
    from spdpose.pipeline.deformnet import DeformNetSession, assignment_product
    from spdpose.runtime.blas_threads import SerialBlas
    from spdpose.train.export import random_inputs

    info = DeformNetSession(args.model, threads=1)
    cores = os.cpu_count() or 1
    t = args.threads
    variants = {
        f"spdpose's (all, threads={t or 'cores'}, no spinning, mem pattern, arena)": {},
        f"threads={max(1, (t or cores) // 2)}": {"threads": max(1, (t or cores) // 2)},
        "spinning (onnxruntime's default)": {"spinning": True},
        "no mem pattern": {"mem_pattern": False},
        "no arena": {"arena": False},
        "extended": {"level": "extended"},
    }
    sessions = {k: _session(args.model, **{"threads": t, **v}) for k, v in variants.items()}
    pts, img, choose, cat, prior = random_inputs(args.batch, info.n_pts, info.crop_size,
                                                 info.nv_prior, len(info.categories))
    feed = {"points": pts, "img": img, "choose": choose, "cat_id": cat, "prior": prior}
    small = np.random.default_rng(0).random((16, 17)), np.random.default_rng(1).random((17, 1024))
    net: dict[str, list[float]] = {k: [] for k in variants}
    after: dict[str, list[float]] = {k: [] for k in variants}
    for s in sessions.values():
        s.run(None, feed)
    with SerialBlas()():  # as DeformNetSession.run and predict hold numpy's BLAS
        for _ in range(args.rounds):
            for k, s in sessions.items():
                for _ in range(args.runs):
                    t = time.perf_counter()
                    assign, deltas = s.run(["assign_mat", "deltas"], feed)
                    t1 = time.perf_counter()
                    assignment_product(assign, prior + deltas)
                    for _ in range(10):
                        small[0] @ small[1]
                    t2 = time.perf_counter()
                    net[k].append(1e3 * (t1 - t) / args.batch)
                    after[k].append(1e3 * (t2 - t1))
    out = {"model": args.model.name, "batch": args.batch, "cores": cores,
           "load": os.getloadavg(), "variants": []}
    for k in variants:
        out["variants"].append({
            "variant": k, "network_ms_per_instance": round(statistics.median(net[k]), 2),
            "spread": [round(min(net[k]), 2), round(max(net[k]), 2)],
            "numpy_after_ms": round(statistics.median(after[k]), 3)})
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
