"""Training steps in float32 against bfloat16 autocast: speed and gradients. Needs PyTorch.

Usage:

    .venv/bin/python benchmarks/bench_train_precision.py HELDOUT_DIR CHECKPOINT --cache DIR \
        [--segmenter SEG_CHECKPOINT --segmenter-cache DIR] [--classifier CLS_CHECKPOINT] \
        [--shapes SHAPES_DIR] [--rounds 12] [--batches 8]

``CHECKPOINT`` is a DeformNet training checkpoint; its batches are cut by ``make_batch`` from the
instances of ``HELDOUT_DIR`` with the checkpoint's own training settings (points per instance,
jitter). With ``--segmenter``, the same two parts run for a segmenter checkpoint on batches
that ``make_seg_batch`` cuts from the frames of ``HELDOUT_DIR``; with ``--classifier``, for an
instance-classifier checkpoint on batches that ``make_classifier_batch`` cuts from the same
instances as the DeformNet's; with ``--shapes`` (a ``spdpose synth shapes`` folder), for the
priors autoencoder at a seeded initialisation (no checkpoint of it is kept) on batches of 32
shapes, as ``spdpose train priors`` draws them.

- **Speed.** One optimiser step (forward, losses, backward, Adam) at the checkpoint's weights
  (the autoencoder's: its seeded initialisation), timed for three variants interleaved in
  rounds so that all see the same load: the trainer before ``--precision`` (float32 on
  ordinary NCHW tensors), float32 on channels-last tensors and bfloat16 autocast on
  channels-last tensors (the two ``--precision`` choices of ``spdpose train deformnet``,
  ``segmenter`` and ``classifier``). The autoencoder's tensors have no image layout: its
  variants are float32 and bfloat16 only. Medians over the rounds after the first two;
  speed-ups over float32 (``speed_up_vs_fp32``) and over the NCHW trainer
  (``speed_up_vs_fp32_nchw``, null for the autoencoder).
- **Gradients.** At the same weights (train mode, the same dropout draws where there is
  dropout), the
  gradient of the loss in bfloat16 against float32 on the same batch: cosine, and the norm of
  the difference over the float32 norm. For scale, the cosine between the float32 gradients of
  consecutive batches (what minibatch noise already changes from one step to the next).

Prints JSON on stdout.
"""

from __future__ import annotations

import functools
import json
import statistics
import time
from pathlib import Path

import heldout_checkpoint  # sibling module: run as python benchmarks/bench_train_precision.py
import numpy as np


def measure(network, batch, losses_of, has_layout, *, rounds: int, batches: int) -> dict:
    """Speed and gradient figures of one network.

    Args:
        network: ``network(channels_last)`` -> a fresh copy at the checkpoint's weights.
        batch: ``batch(k)`` -> the k-th batch.
        losses_of: ``losses_of(net, batch, precision[, nhwc=True])`` -> the scalar loss the
            trainer minimises (``nhwc=False``, asked only when ``has_layout``: on the
            trainer's earlier NCHW layout).
        has_layout: whether the network takes images (then the trainer before --precision,
            float32 on ordinary NCHW tensors, is timed too).
    """
    import torch

    variants = {
        "fp32": (network(True), lambda net, b: losses_of(net, b, "fp32")),
        "bf16": (network(True), lambda net, b: losses_of(net, b, "bf16")),
    }
    if has_layout:
        variants = {"fp32_nchw": (network(False),
                                  lambda net, b: losses_of(net, b, "fp32", nhwc=False)),
                    **variants}
    opts = {k: torch.optim.Adam(v[0].parameters(), lr=1e-5) for k, v in variants.items()}
    times: dict[str, list[float]] = {k: [] for k in variants}
    for r in range(rounds):
        b = batch(1000 + r)
        for name, (net, loss_of) in variants.items():
            t0 = time.perf_counter()
            loss = loss_of(net, b)
            opts[name].zero_grad()
            loss.backward()
            opts[name].step()
            times[name].append(time.perf_counter() - t0)
    speed = {k: statistics.median(v[2:]) * 1000.0 for k, v in times.items()}

    def gradient(net, b, precision: str, seed: int):
        torch.manual_seed(seed)  # the same dropout masks in both precisions
        net.zero_grad()
        loss = losses_of(net, b, precision)
        loss.backward()
        return float(loss.detach()), torch.cat([p.grad.flatten() for p in net.parameters()])

    def cosine(a, b) -> float:
        a, b = a.double(), b.double()
        return float(a @ b / (a.norm() * b.norm()))

    net = network(True)
    rows, previous = [], None
    for k in range(batches):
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

    return {
        "step_ms_median": speed,
        "speed_up_vs_fp32": {k: speed["fp32"] / v for k, v in speed.items()},
        "speed_up_vs_fp32_nchw": ({k: speed["fp32_nchw"] / v for k, v in speed.items()}
                                  if has_layout else None),
        "gradients": {"cosine_median": med("cosine"),
                      "cosine_min": min(r["cosine"] for r in rows),
                      "relative_difference_median": med("relative_difference"),
                      "relative_difference_max": max(r["relative_difference"] for r in rows),
                      "loss_relative_difference_median": statistics.median(
                          abs(r["loss_bf16"] - r["loss_fp32"]) / r["loss_fp32"] for r in rows),
                      "cosine_between_batches_median": med("cosine_previous_batch"),
                      "batches": rows},
    }


def _from_checkpoint(make, weights: dict):
    """``network(channels_last)`` -> a fresh ``make()`` in train mode holding ``weights``."""
    import torch

    def network(channels_last: bool):
        net = make()
        net.load_state_dict(weights)
        net.train()
        return net.to(memory_format=torch.channels_last) if channels_last else net

    return network


def deformnet_problem(args, held):
    """(network, batch, losses_of, has_layout, facts) of the DeformNet checkpoint."""
    import torch

    from spdpose.train.deformnet_train import TrainSettings, forward_losses, make_batch

    saved, data, priors = held()
    settings = TrainSettings(**saved["settings"])

    def network(channels_last: bool):
        net = heldout_checkpoint.network(saved, train=True)
        return net.to(memory_format=torch.channels_last) if channels_last else net

    def batch(k: int) -> tuple:
        rng = np.random.default_rng([7, k])
        idx = rng.choice(len(data), size=settings.batch, replace=len(data) < settings.batch)
        return make_batch(data, idx, priors, settings, rng)

    facts = {"checkpoint": str(args.checkpoint), "step": saved["state"]["step"],
             "batch": settings.batch, "train_points": settings.train_points}

    def losses_of(net, b, precision, nhwc=True):
        return forward_losses(net, b, precision, nhwc=nhwc)["total"]

    return network, batch, losses_of, True, facts


def segmenter_problem(args, held):  # noqa: ARG001 - its own frames
    """(network, batch, losses_of, has_layout, facts) of the segmenter checkpoint."""
    import torch

    from spdpose.categories import CATEGORIES
    from spdpose.detect.rgbd import RgbdInputSpec
    from spdpose.train.segmenter import (
        RgbdSegNet,
        SegSettings,
        build_frames,
        class_weights,
        make_seg_batch,
        segmenter_losses,
        segnet_config,
    )

    saved = torch.load(args.segmenter, weights_only=True)
    settings = SegSettings(**{**saved["settings"], "crop": tuple(saved["settings"]["crop"])})
    spec = RgbdInputSpec(**saved["spec"])
    frames = build_frames([args.folder], args.segmenter_cache, spec, workers=2)
    weight = None
    if settings.class_balance:
        weight = torch.from_numpy(class_weights(frames.classes, len(CATEGORIES) + 1,
                                                settings.class_balance))

    network = _from_checkpoint(lambda: RgbdSegNet(len(CATEGORIES), segnet_config(saved)), saved["model"])

    def batch(k: int) -> tuple:
        rng = np.random.default_rng([7, k])
        idx = rng.choice(len(frames.rgb), size=settings.batch, replace=False)
        return make_seg_batch(frames, idx, spec, settings, rng)

    def losses_of(net, b, precision, nhwc=True):
        cls, bnd = segmenter_losses(net, b, settings, weight, precision, nhwc=nhwc)
        return cls + settings.boundary_weight * bnd

    facts = {"checkpoint": str(args.segmenter), "step": saved["state"]["step"],
             "batch": settings.batch, "crop": list(settings.crop)}
    return network, batch, losses_of, True, facts


def classifier_problem(args, held):
    """(network, batch, losses_of, has_layout, facts) of the classifier checkpoint."""
    import torch

    from spdpose.categories import CATEGORIES
    from spdpose.detect.classifier import ClassifierSpec
    from spdpose.train.classifier import (
        ClassifierSettings,
        InstanceClassifierNet,
        classifier_loss,
        make_classifier_batch,
    )

    saved = torch.load(args.classifier, weights_only=True)
    settings = ClassifierSettings(**saved["settings"])
    spec = ClassifierSpec(**saved["spec"])
    _, data, _ = held()
    if data.crops.shape[1] != spec.crop_size:
        raise SystemExit(f"the DeformNet's cut is {data.crops.shape[1]} px, the classifier's "
                         f"{spec.crop_size} px")

    network = _from_checkpoint(lambda: InstanceClassifierNet(len(CATEGORIES)), saved["model"])

    def batch(k: int) -> tuple:
        rng = np.random.default_rng([7, k])
        idx = rng.integers(0, len(data), size=settings.batch)
        return make_classifier_batch(data, idx, spec, rng, colour_gain=settings.colour_gain)

    facts = {"checkpoint": str(args.classifier), "step": saved["state"]["step"],
             "batch": settings.batch, "crop": spec.crop_size}

    def losses_of(net, b, precision, nhwc=True):
        return classifier_loss(net, b, settings, precision, nhwc=nhwc)

    return network, batch, losses_of, True, facts


def priors_problem(args, held):  # noqa: ARG001 - its own shapes
    """(network, batch, losses_of, has_layout, facts) of the priors autoencoder."""
    import torch

    from spdpose.train.priors import PointAutoencoder, load_collection, priors_loss, subsample_shapes

    shapes = np.concatenate(list(load_collection(args.shapes).values()))
    torch.manual_seed(0)
    state = PointAutoencoder(1024).state_dict()

    def network(channels_last: bool):  # noqa: ARG001 - no image layout here
        net = PointAutoencoder(1024)
        net.load_state_dict(state)
        return net.train()

    def batch(k: int) -> torch.Tensor:
        rng = np.random.default_rng([7, k])
        picked = rng.choice(len(shapes), 32, replace=False)  # as in one epoch's permutation
        return torch.from_numpy(subsample_shapes(shapes[picked], 1024, rng))

    facts = {"shapes": str(args.shapes), "n_shapes": len(shapes), "batch": 32,
             "initialisation": "torch.manual_seed(0)"}
    return network, batch, priors_loss, False, facts


def main() -> None:  # noqa: D103
    ap = heldout_checkpoint.parser(__doc__)
    ap.add_argument("--segmenter", type=Path, help="a segmenter training checkpoint too")
    ap.add_argument("--segmenter-cache", type=Path,
                    help="folder for the segmenter's resized frames (with --segmenter)")
    ap.add_argument("--classifier", type=Path, help="an instance-classifier checkpoint too")
    ap.add_argument("--shapes", type=Path,
                    help="a `spdpose synth shapes` folder: the priors autoencoder too")
    ap.add_argument("--rounds", type=int, default=12)
    ap.add_argument("--batches", type=int, default=8)
    args = ap.parse_args()
    if args.rounds < 3:
        ap.error("--rounds must be at least 3 (the first two are warm-up)")
    if args.batches < 2:
        ap.error("--batches must be at least 2 (gradients are compared between batches)")
    if args.segmenter is not None and args.segmenter_cache is None:
        ap.error("--segmenter needs --segmenter-cache")
    problems = {"deformnet": deformnet_problem}
    if args.segmenter is not None:
        problems["segmenter"] = segmenter_problem
    if args.classifier is not None:
        problems["classifier"] = classifier_problem
    if args.shapes is not None:
        problems["priors"] = priors_problem
    report = {"threads": args.threads, "rounds": args.rounds}
    # The DeformNet's and the classifier's batches come from the same held-out instances:
    # read them (and the checkpoint) once.
    held = functools.cache(lambda: heldout_checkpoint.load(args))
    for name, make in problems.items():
        network, batch, losses_of, has_layout, facts = make(args, held)
        report[name] = facts | measure(network, batch, losses_of, has_layout,
                                       rounds=args.rounds, batches=args.batches)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
