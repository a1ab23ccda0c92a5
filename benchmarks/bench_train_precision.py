"""DeformNet training step: float32 against bfloat16 autocast, speed and gradients. Needs PyTorch.

Usage:

    .venv/bin/python benchmarks/bench_train_precision.py HELDOUT_DIR CHECKPOINT --cache DIR \
        [--rounds 12] [--batches 8] [--threads 2]

Two parts, both on batches that ``make_batch`` cuts from the instances of ``HELDOUT_DIR`` with
the checkpoint's own training settings (points per instance, jitter):

- **Speed.** One optimiser step (``forward_losses``, backward, Adam) at the checkpoint's
  weights, timed for three variants interleaved in rounds so that all see the same load: the
  previous trainer's float32 on ordinary (NCHW) tensors, float32 on channels-last tensors, and
  bfloat16 autocast on channels-last tensors (the two ``--precision`` choices of
  ``spdpose train deformnet``). Medians over the rounds after the first two.
- **Gradients.** At the checkpoint's weights (train mode, the same dropout draws), the
  gradient of the total loss in bfloat16 against float32 on the same batch: cosine and norm of
  the difference over the float32 norm. For scale, the cosine between the float32 gradients of
  consecutive batches (what minibatch noise already changes from one step to the next).

Prints JSON on stdout.
"""

from __future__ import annotations

import json
import statistics
import time

import heldout_checkpoint  # sibling module: run as python benchmarks/bench_train_precision.py
import numpy as np


def main() -> None:  # noqa: D103
    ap = heldout_checkpoint.parser(__doc__)
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument("--batches", type=int, default=8)
    args = ap.parse_args()
    import torch

    from spdpose.train.deformnet_train import (
        TrainSettings,
        forward_losses,
        make_batch,
        spd_losses,
    )

    saved, data, priors = heldout_checkpoint.load(args)
    settings = TrainSettings(**saved["settings"])

    def network(channels_last: bool):
        net = heldout_checkpoint.network(saved, train=True)
        return net.to(memory_format=torch.channels_last) if channels_last else net

    def batch(k: int) -> tuple:
        rng = np.random.default_rng([7, k])
        idx = rng.choice(len(data), size=settings.batch, replace=len(data) < settings.batch)
        return make_batch(data, idx, priors, settings, rng)

    def nchw_losses(net, b):  # the trainer before --precision: no layout change, no autocast
        points, img, choose, cat, prior, nocs, model = b
        assign, deltas = net(points, img, choose, cat, prior)
        return spd_losses(assign, deltas, prior, nocs, model)

    variants = {
        "fp32_nchw": (network(False), nchw_losses),
        "fp32": (network(True), lambda net, b: forward_losses(net, b, "fp32")),
        "bf16": (network(True), lambda net, b: forward_losses(net, b, "bf16")),
    }
    opts = {k: torch.optim.Adam(v[0].parameters(), lr=1e-5) for k, v in variants.items()}
    times: dict[str, list[float]] = {k: [] for k in variants}
    for r in range(args.rounds):
        b = batch(1000 + r)
        for name, (net, losses_of) in variants.items():
            t0 = time.perf_counter()
            losses = losses_of(net, b)
            opts[name].zero_grad()
            losses["total"].backward()
            opts[name].step()
            times[name].append(time.perf_counter() - t0)
    speed = {k: statistics.median(v[2:]) * 1000.0 for k, v in times.items()}

    def gradient(net, b, precision: str, seed: int) -> tuple[float, torch.Tensor]:
        torch.manual_seed(seed)  # the same dropout masks in both precisions
        net.zero_grad()
        losses = forward_losses(net, b, precision)
        losses["total"].backward()
        return (float(losses["total"].detach()),
                torch.cat([p.grad.flatten() for p in net.parameters()]))

    def cosine(a, b) -> float:
        return float(a.double() @ b.double() / (a.double().norm() * b.double().norm()))

    net = network(True)
    rows, previous = [], None
    for k in range(args.batches):
        b = batch(k)
        l32, g32 = gradient(net, b, "fp32", k)
        l16, g16 = gradient(net, b, "bf16", k)
        rows.append({"loss_fp32": l32, "loss_bf16": l16, "cosine": cosine(g32, g16),
                     "relative_difference": float((g16 - g32).norm() / g32.norm()),
                     "cosine_previous_batch": (None if previous is None
                                               else cosine(g32, previous))})
        previous = g32

    def med(key: str) -> float:
        return statistics.median(r[key] for r in rows if r[key] is not None)

    print(json.dumps({
        "checkpoint": str(args.checkpoint), "step": saved["state"]["step"],
        "batch": settings.batch, "train_points": settings.train_points,
        "threads": args.threads, "rounds": args.rounds,
        "step_ms_median": speed,
        "speed_up_vs_fp32_nchw": {k: speed["fp32_nchw"] / v for k, v in speed.items()},
        "gradients": {"cosine_median": med("cosine"),
                      "cosine_min": min(r["cosine"] for r in rows),
                      "relative_difference_median": med("relative_difference"),
                      "relative_difference_max": max(r["relative_difference"] for r in rows),
                      "loss_difference_median": statistics.median(
                          abs(r["loss_bf16"] - r["loss_fp32"]) for r in rows),
                      "cosine_between_batches_median": med("cosine_previous_batch"),
                      "batches": rows},
    }, indent=1))


if __name__ == "__main__":
    main()
