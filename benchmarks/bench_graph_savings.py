"""The split-heads graph saving of the default export, against selected rows alone.

The first layer of the assignment and deformation heads is a 1x1 convolution over the
concatenation of per-point features with two global vectors (instance global and category
global) repeated at every point. Its weight splits into a per-point part and a global part:
``W [local; g1; g2] + b = W_l local + (W_1 g1 + W_2 g2 + b)``, the second term computed once per
instance. At the official size this removes 4.3 of the 36.2 GFLOP per instance (and the
(B, 2176, 1024) and (B, 2112, 1024) concatenations); for the light network 0.54 of 1.50. The
assignment's last (selected-rows) product is also taken in the (points, prior points) order the
output has, instead of computing the transpose and transposing it (a (B, 1024, 1024) copy).

The saving is ``DeformNet(split_heads=True)`` in ``spdpose/train/network.py`` and is on in
``spdpose export deformnet`` by default (``--no-split-heads`` turns it off). This script exports
the same weights with and without it through ``spdpose.train.export.export_network`` (each verified against
the literal all-rows PyTorch network within 1e-4), and times them in onnxruntime in interleaved
rounds. Prints JSON: ms per instance of each, the speed-up, and the largest output differences
of the variant from the default export on random inputs (the function is the same; only the
order of float32 sums differs). Needs PyTorch.

Usage:

    .venv/bin/python benchmarks/bench_graph_savings.py --checkpoint models/checkpoints/deformnet_lite.pt \
        --compare spdpose/models/deformnet_lite.onnx OUT_DIR
    .venv/bin/python benchmarks/bench_graph_savings.py --official-random OUT_DIR
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

PRIORS = Path(__file__).resolve().parents[1] / "models" / "priors" / "priors_synth.npy"


def saved_gflop(cfg, n_pts: int) -> float:
    """GFLOP per instance the split removes: the global columns of both first head layers."""
    g = cfg.inst_global[-1] + cfg.cat_global[-1]
    return 2.0 * cfg.head[0] * g * (n_pts + cfg.nv_prior) / 1e9


def main() -> None:  # noqa: D103
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", type=Path, help="a `spdpose train deformnet` checkpoint")
    src.add_argument("--official-random", action="store_true",
                     help="the official-size network with random weights (seed 0)")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--threads", type=int, default=0)
    parser.add_argument("--compare", type=Path, help="a DeformNet file that should hold the "
                        "same weights (e.g. the bundled model exported from --checkpoint): "
                        "its largest output difference from the default export is reported")
    args = parser.parse_args()
    import torch

    from spdpose.categories import CATEGORIES
    from spdpose.models.info import inspect_model
    from spdpose.pipeline.deformnet import DeformNetSession
    from spdpose.train.export import export_network, load_priors, random_inputs
    from spdpose.train.network import DeformNet, DeformNetConfig

    torch.set_num_threads(args.threads or os.cpu_count() or 1)
    if args.checkpoint:
        saved = torch.load(args.checkpoint, weights_only=True)
        cfg = DeformNetConfig.from_dict(saved["config"])
        crop = int(saved["crop_size"])
        state = saved["model"]
        name = args.checkpoint.stem
    else:
        torch.manual_seed(0)
        cfg, crop = DeformNetConfig(), 192
        state = DeformNet(cfg).state_dict()
        name = "official_random"
    priors = load_priors(PRIORS, cfg.n_cat, cfg.nv_prior)
    args.out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for variant, split, tag in (("selected rows (--no-split-heads)", False, "selected"),
                                ("split heads (default export)", True, "split")):
        net = DeformNet(cfg, select_rows=True, split_heads=split)
        net.load_state_dict(state)
        path = args.out / f"{name}_{tag}.onnx"
        export_network(net.eval(), priors, path, categories=list(CATEGORIES), crop_size=crop,
                       n_pts=1024, name=path.stem)
        paths[variant] = path
    threads = args.threads
    sessions = {k: DeformNetSession(p, threads=threads) for k, p in paths.items()}
    s0 = next(iter(sessions.values()))
    pts, img, choose, cat, _ = random_inputs(args.batch, s0.n_pts, s0.crop_size, s0.nv_prior,
                                             len(s0.categories), seed=3)
    feed = {"points": pts, "img": img, "choose": choose, "cat_id": cat}
    outs = {k: s.run(**feed) for k, s in sessions.items()}  # also the warm-up
    times: dict[str, list[float]] = {k: [] for k in sessions}
    for _ in range(args.rounds):
        for k, s in sessions.items():
            for _ in range(args.runs):
                t = time.perf_counter()
                s.run(**feed)
                times[k].append(1e3 * (time.perf_counter() - t) / args.batch)
    ref_key = next(iter(sessions))
    gflop = inspect_model(paths[ref_key]).gflop
    result = {"network": name, "batch": args.batch, "threads": threads or os.cpu_count(),
              "load": [round(v, 2) for v in os.getloadavg()],
              "gflop_default": round(gflop, 3) if gflop else None,
              "gflop_saved": round(saved_gflop(cfg, s0.n_pts), 3), "variants": []}
    for k in sessions:
        med = statistics.median(times[k])
        result["variants"].append({
            "variant": k, "file": paths[k].name, "ms_per_instance": round(med, 2),
            "spread_ms": [round(min(times[k]), 2), round(max(times[k]), 2)],
            "speed_up": round(statistics.median(times[ref_key]) / med, 3),
            "max_abs_diff_nocs": float(np.abs(outs[k].nocs - outs[ref_key].nocs).max()),
            "max_abs_diff_shape": float(np.abs(outs[k].shape - outs[ref_key].shape).max())})
    if args.compare:
        other = DeformNetSession(args.compare, threads=threads).run(**feed)
        ref = outs[ref_key]
        result["compare"] = {"file": str(args.compare),
                             "max_abs_diff_nocs": float(np.abs(other.nocs - ref.nocs).max()),
                             "max_abs_diff_shape": float(np.abs(other.shape - ref.shape).max())}
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
