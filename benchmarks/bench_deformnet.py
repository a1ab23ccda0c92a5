"""DeformNet speed in onnxruntime against the compute bound of this machine.

The compute bound of a network is its GFLOP per instance divided by the GFLOP/s that a large
float32 matrix product reaches here, measured in the same run. Usage:

    .venv/bin/python benchmarks/bench_deformnet.py [--model FILE.onnx ...] [--runs 7] [--threads 2]

Without --model it builds the official-size network with random weights (needs PyTorch) and
exports it twice with ``spdpose.train.export``: all rows of the last layers (the reference's
graph) and only the selected category's rows (``--select-rows``, the export's default). Models
are timed in turn within each round, so they see the same load. ``--nocs-numpy`` adds a row
per model whose softmax and ``A @ M`` run in numpy (``DeformNetSession(nocs_in_graph=False)``)
beside the default, which appends them to the graph. Prints JSON on stdout.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from spdpose.bench import matmul_gflops


def time_session(session, batch: int, runs: int) -> list[float]:
    """Seconds per run of the DeformNet session's network on a batch of random inputs."""
    from spdpose.train.export import random_inputs

    inputs = random_inputs(batch, session.n_pts, session.crop_size, session.nv_prior,
                           len(session.categories))
    feed = dict(points=inputs[0], img=inputs[1], choose=inputs[2], cat_id=inputs[3])
    session.run(**feed)
    out = []
    for _ in range(runs):
        t = time.perf_counter()
        session.run(**feed)
        out.append(time.perf_counter() - t)
    return out


def main() -> None:  # noqa: D103
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, action="append")
    parser.add_argument("--runs", type=int, default=7)
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--nocs-numpy", action="store_true",
                        help="also time each model with the softmax and A @ M in numpy")
    args = parser.parse_args()
    from spdpose.models.info import inspect_model
    from spdpose.pipeline.deformnet import DeformNetSession

    tmp = None
    models = list(args.model or [])
    if not models:
        import torch

        from spdpose.categories import CATEGORIES
        from spdpose.train.export import export_network
        from spdpose.train.network import DeformNet

        torch.manual_seed(0)
        tmp = tempfile.TemporaryDirectory()
        priors = np.random.default_rng(0).uniform(-0.4, 0.4, (6, 1024, 3)).astype(np.float32)
        net = DeformNet()
        for select in (False, True):
            net.select_rows = select
            path = Path(tmp.name) / f"official_random_{'selected' if select else 'all'}_rows.onnx"
            export_network(net, priors, path, categories=list(CATEGORIES),
                           name=f"official-size-random-{'selected' if select else 'all'}-rows")
            models.append(path)
    sessions = {}
    for m in models:
        gflop = inspect_model(m).gflop
        sessions[m.name] = (DeformNetSession(m, threads=args.threads), gflop)
        if args.nocs_numpy:
            sessions[f"{m.name} (numpy softmax)"] = (
                DeformNetSession(m, threads=args.threads, nocs_in_graph=False), gflop)
    # Interleave the matrix-product and network measurements so all see the same load.
    rates: list[float] = []
    t1: dict[str, list[float]] = {k: [] for k in sessions}
    t4: dict[str, list[float]] = {k: [] for k in sessions}
    for _ in range(3):
        rates.append(matmul_gflops(2048, 7))
        for key, (session, _) in sessions.items():
            t1[key] += time_session(session, 1, args.runs)
            t4[key] += time_session(session, 4, max(2, args.runs // 2))
    rate = statistics.median(rates)
    out = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores",
           "threads": args.threads, "matmul_gflops": round(rate, 1), "models": []}
    for key, (_, gflop) in sessions.items():
        bound_ms = gflop / rate * 1e3
        one = statistics.median(t1[key]) * 1e3
        four = statistics.median(t4[key]) * 1e3 / 4
        out["models"].append({
            "model": key, "gflop_per_instance": round(gflop, 3),
            "compute_bound_ms_per_instance": round(bound_ms, 1),
            "network_ms_per_instance_batch1": round(one, 1),
            "network_ms_per_instance_batch4": round(four, 1),
            "ratio_to_bound_batch1": round(one / bound_ms, 3),
            "ratio_to_bound_batch4": round(four / bound_ms, 3),
            "spread_ms_batch1": [round(min(t1[key]) * 1e3, 1), round(max(t1[key]) * 1e3, 1)],
        })
    print(json.dumps(out, indent=2))
    if tmp is not None:
        tmp.cleanup()


if __name__ == "__main__":
    main()
