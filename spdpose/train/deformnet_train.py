"""Training DeformNet with the paper's four losses (section 3.3), resumable, on the CPU.

Loss = 5.0 Chamfer(M, M_gt) + 1.0 correspondence + 1e-4 entropy(A) + 0.01 deformation, with
M = prior + deltas the reconstruction, A = softmax of the assignment logits over the prior's
points, and ``A @ M`` the predicted NOCS coordinates of the observed points. The correspondence
term is the reference's smooth L1 (threshold 0.1, summed over x, y, z) against NOCS targets to
which the symmetry Map operator was applied (:mod:`spdpose.train.deformnet_data`).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F  # noqa: N812 - the usual alias

from spdpose.pipeline.preprocess import IMAGENET_MEAN, IMAGENET_STD
from spdpose.train.checkpoint import Checkpoint, log_settings_changes, run_steps
from spdpose.train.deformnet_data import InstanceSet
from spdpose.train.export import deformnet_trace
from spdpose.train.init_from import start_from_onnx
from spdpose.train.network import DeformNet, DeformNetConfig
from spdpose.train.precision import autocast, channels_last, check_precision, image_layout

#: Loss weights of the paper.
WEIGHT_CHAMFER = 5.0
WEIGHT_CORR = 1.0
WEIGHT_ENTROPY = 1e-4
WEIGHT_DEFORM = 0.01
#: Smooth-L1 threshold of the correspondence loss (NOCS units), as the reference.
CORR_THRESHOLD = 0.1

#: The light network: about 1.5 GFLOP per instance at a 96 px crop and 1024 points.
LITE_CONFIG = DeformNetConfig(
    stem=16, widths=(16, 32, 64, 64), blocks=(1, 1, 1, 1), psp_reduction=16, up=(64, 32, 32),
    psp_out=32, color=32, geometry=(32, 32, 32), inst_global=(64, 256), cat_local=(32, 32, 32),
    cat_global=(64, 256), head=(256, 128))
LITE_CROP = 96
#: Observed points per instance of the light DeformNet's exported file.
EXPORT_POINTS = 1024


@dataclass
class TrainSettings:
    """Knobs of a DeformNet training run (stored in the checkpoint).

    Attributes:
        steps: total optimiser steps of the run (the cosine schedule spans them).
        batch: instances per step.
        lr: peak Adam learning rate; decays to ``lr * lr_floor`` along a cosine.
        train_points: observed points sampled per instance and step (inference uses n_pts).
        seed: seed of initialisation and sampling.
        shift_m: uniform random translation of an instance's points, metres (reference: 0.01).
        colour_jitter: brightness / contrast jitter amplitude of the colour crops.
    """

    steps: int = 4000
    batch: int = 16
    lr: float = 1e-3
    lr_floor: float = 0.05
    train_points: int = 1024
    seed: int = 0
    shift_m: float = 0.01
    colour_jitter: float = 0.2


def smooth_l1_corr(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The reference's correspondence loss: per coordinate |d|^2 / (2 t) below t, |d| - t/2
    above, summed over x, y, z and averaged over points and instances.

    Args:
        pred, target: (B, N, 3) NOCS coordinates.
    """
    diff = (pred - target).abs()
    per = torch.where(diff > CORR_THRESHOLD, diff - CORR_THRESHOLD / 2.0,
                      diff.pow(2) / (2.0 * CORR_THRESHOLD))
    return per.sum(dim=2).mean()


def _lift(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, N, 5) lifts of (B, N, 3) points whose products give squared distances."""
    sq = x.pow(2).sum(2, keepdim=True)
    one = torch.ones_like(sq)
    return torch.cat([x, sq, one], 2), torch.cat([-2.0 * x, one, sq], 2)


def chamfer_fast(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Symmetric Chamfer distance (mean squared nearest distance each way), (B,) values.

    Nearest neighbours are found without gradient tracking and the distances recomputed for
    the matched pairs, which gives the same value and gradient as differentiating through the
    full distance matrix at a fraction of the cost. Each direction's squared distances come from
    one product of lifted points, ``[x, |x|^2, 1] . [-2y, 1, |y|^2] = |x - y|^2``, and are
    reduced along their contiguous last axis: the (B, N, M) matrix is never built from
    broadcast sums, and never reduced along its strided middle axis (about 3x faster in all at
    B = 16, N = M = 1024 on the CPU).

    Args:
        a: (B, N, 3); b: (B, M, 3).
    """
    with torch.no_grad():
        pa, qa = _lift(a)
        pb, qb = _lift(b)
        ia = torch.bmm(pa, qb.transpose(1, 2)).min(dim=2).indices
        ib = torch.bmm(pb, qa.transpose(1, 2)).min(dim=2).indices
    near_b = torch.gather(b, 1, ia.unsqueeze(2).expand(-1, -1, 3))
    near_a = torch.gather(a, 1, ib.unsqueeze(2).expand(-1, -1, 3))
    return (a - near_b).pow(2).sum(2).mean(1) + (b - near_a).pow(2).sum(2).mean(1)


def spd_losses(assign: torch.Tensor, deltas: torch.Tensor, prior: torch.Tensor,
               nocs: torch.Tensor, model: torch.Tensor) -> dict[str, torch.Tensor]:
    """The four losses and their weighted total.

    Args:
        assign: (B, N, nv) assignment logits.
        deltas: (B, nv, 3) deformations.
        prior: (B, nv, 3) priors.
        nocs: (B, N, 3) NOCS targets of the observed points.
        model: (B, P, 3) ground-truth model points.
    """
    shape = prior + deltas
    log_a = F.log_softmax(assign, dim=2)
    soft = log_a.exp()
    coords = torch.bmm(soft, shape)
    losses = {
        "chamfer": chamfer_fast(shape, model).mean(),
        "corr": smooth_l1_corr(coords, nocs),
        "entropy": -(soft * log_a).sum(dim=2).mean(),
        "deform": deltas.norm(dim=2).mean(),
    }
    losses["total"] = (WEIGHT_CHAMFER * losses["chamfer"] + WEIGHT_CORR * losses["corr"]
                       + WEIGHT_ENTROPY * losses["entropy"] + WEIGHT_DEFORM * losses["deform"])
    return losses


def make_batch(data: InstanceSet, idx: np.ndarray, priors: np.ndarray, settings: TrainSettings,
               rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
    """Sample points, jitter colour and position, normalise: the network inputs and targets.

    Returns:
        points (B, n, 3), img (B, 3, S, S), choose (B, n), cat_id (B,), prior (B, nv, 3),
        nocs (B, n, 3), model (B, P, 3).
    """
    n = settings.train_points
    counts = data.counts[idx]
    # Each instance's first ``count`` entries are distinct; draw n of them (with repeats only
    # when there are fewer than n), as the reference's sampling does.
    pick = np.stack([rng.choice(c, size=n, replace=bool(c < n)) for c in counts])
    rows = idx[:, None]
    points = data.points[rows, pick].copy()
    points += rng.uniform(-settings.shift_m, settings.shift_m, (len(idx), 1, 3)).astype(np.float32)
    points += np.clip(0.001 * rng.standard_normal(points.shape), -0.005, 0.005).astype(np.float32)
    crops = data.crops[idx].astype(np.float32) / np.float32(255.0)
    j = settings.colour_jitter
    gain = rng.uniform(1 - j, 1 + j, (len(idx), 1, 1, 1)).astype(np.float32)
    contrast = rng.uniform(1 - j, 1 + j, (len(idx), 1, 1, 1)).astype(np.float32)
    mean = crops.mean(axis=(1, 2, 3), keepdims=True)
    crops = np.clip((crops - mean) * contrast + mean * gain, 0.0, 1.0)
    img = ((crops - IMAGENET_MEAN) / IMAGENET_STD).transpose(0, 3, 1, 2)
    cat = data.cat_ids[idx]
    return (torch.from_numpy(points), torch.from_numpy(np.ascontiguousarray(img)),
            torch.from_numpy(data.choose[rows, pick].astype(np.int64)), torch.from_numpy(cat),
            torch.from_numpy(priors[cat]), torch.from_numpy(data.nocs[rows, pick]),
            torch.from_numpy(data.models[idx]))


def forward_losses(net: DeformNet, batch: tuple[torch.Tensor, ...], precision: str = "fp32", *,
                   nhwc: bool = True) -> dict[str, torch.Tensor]:
    """The network's forward pass on a :func:`make_batch` batch and :func:`spd_losses`.

    With ``precision="bf16"`` the network runs under bfloat16 autocast; its outputs are taken
    back to float32 before the softmax and the losses, which stay in float32 throughout.
    ``nhwc`` is the colour crops' layout (:func:`~spdpose.train.precision.image_layout`).
    """
    points, img, choose, cat, prior, nocs, model = batch
    img = image_layout(img, nhwc)
    with autocast(precision):
        assign, deltas = net(points, img, choose, cat, prior)
    return spd_losses(assign.float(), deltas.float(), prior, nocs, model)


def learning_rate(step: int, settings: TrainSettings) -> float:
    """Cosine decay from ``lr`` to ``lr * lr_floor`` over ``steps``."""
    t = min(step / max(settings.steps, 1), 1.0)
    floor = settings.lr_floor
    return settings.lr * (floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * t)))


@dataclass
class TrainState:
    """Where a run stands (saved in the checkpoint)."""

    step: int = 0
    samples: int = 0
    seconds: float = 0.0
    #: Steps by arithmetic (``fp32``, ``bf16``), as far as the checkpoint recorded them.
    precision_steps: dict[str, int] = field(default_factory=dict)


def train_deformnet(data: InstanceSet, priors: np.ndarray, checkpoint: Path, *,
                    settings: TrainSettings, cfg: DeformNetConfig = LITE_CONFIG,
                    crop_size: int = LITE_CROP, threads: int = 0, precision: str = "fp32",
                    save_every_s: float = 300.0, max_seconds: float | None = None, log=None,
                    saved: dict | None = None, lr_floor: float | None = None,
                    init_from: Path | None = None,
                    ) -> tuple[DeformNet, TrainState, TrainSettings]:
    """Train (or resume) until ``settings.steps`` or ``max_seconds`` of this call.

    A resumed run keeps the settings saved in its checkpoint except ``steps`` (a larger value
    continues the run under a new cosine schedule of that length) and, when given,
    ``lr_floor``, and logs those of ``settings`` that it does not use.

    Args:
        data: instances from :func:`spdpose.train.deformnet_data.build_instances`.
        priors: (n_cat, nv, 3) float32.
        checkpoint: resumed from when it exists; written atomically every ``save_every_s``
            seconds, at the end and on an interrupt.
        precision: ``fp32`` or ``bf16`` (:mod:`spdpose.train.precision`), for this call.
        saved: ``checkpoint`` as the caller loaded it already
            (:func:`spdpose.train.checkpoint.read_checkpoint`), so that it is read once.
        lr_floor: the end of the cosine as a fraction of the peak, from this call on (a
            resumed run's last stretch can anneal lower than its checkpoint's floor); saved in
            the checkpoint. None: ``settings.lr_floor``, or the checkpoint's when resuming.
        init_from: a DeformNet ONNX file of this configuration whose weights a new run starts
            from (:mod:`spdpose.train.init_from`).

    Returns:
        The network, where the run stands, and the settings it ran with.

    Raises:
        ValueError: the checkpoint holds another network configuration or crop size, or
            ``precision`` is unknown.
    """
    check_precision(precision)
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(settings.seed)
    net = DeformNet(cfg, select_rows=True)
    opt = torch.optim.Adam(net.parameters(), lr=settings.lr)

    def same_network(saved: dict) -> None:
        if saved["config"] != cfg.to_dict() or int(saved["crop_size"]) != crop_size:
            raise ValueError(f"{checkpoint}: checkpoint of another network configuration")

    ckpt = Checkpoint(checkpoint, net, opt, {"config": cfg.to_dict(), "crop_size": crop_size,
                                             "settings": asdict(settings)}, check=same_network,
                      saved=saved)
    if "settings" in ckpt.saved:
        # A given lr_floor is used, not kept from the checkpoint: it is logged below instead.
        taken = ("steps",) if lr_floor is None else ("steps", "lr_floor")
        log_settings_changes(log, ckpt.saved["settings"], asdict(settings), kept=True,
                             ignore=taken)
        settings = TrainSettings(**{**ckpt.saved["settings"], "steps": settings.steps})
    if lr_floor is not None:
        if lr_floor != settings.lr_floor and log is not None:
            log(f"learning-rate floor {settings.lr_floor:g} -> {lr_floor:g} of the peak "
                f"from step {ckpt.state['step']} on")
        settings = replace(settings, lr_floor=float(lr_floor))
    ckpt.extra["settings"] = asdict(settings)
    if "grown_from" in ckpt.saved:  # spdpose.train.grow: kept in every later save
        ckpt.extra["grown_from"] = ckpt.saved["grown_from"]
    start_from_onnx(ckpt, init_from, deformnet_trace(cfg.n_cat, cfg.nv_prior, crop_size=crop_size,
                                                     n_pts=EXPORT_POINTS), log)
    priors = np.ascontiguousarray(priors, np.float32)
    net.train()
    state = ckpt.state
    running: dict[str, float] = {}
    logged = [state["step"]]  # a resumed run's first line covers fewer than 25 steps

    def step() -> None:
        rng = np.random.default_rng([settings.seed, state["step"]])
        idx = rng.choice(len(data), size=settings.batch, replace=len(data) < settings.batch)
        points, img, choose, cat, prior, nocs, model = make_batch(data, idx, priors, settings, rng)
        for group in opt.param_groups:
            group["lr"] = learning_rate(state["step"], settings)
        losses = forward_losses(net, (points, img, choose, cat, prior, nocs, model), precision)
        opt.zero_grad()
        losses["total"].backward()
        opt.step()
        ckpt.advance(len(idx), precision)
        for k, v in losses.items():
            running[k] = running.get(k, 0.0) + float(v.detach())
        if log is not None and state["step"] % 25 == 0:
            avg = {k: v / (state["step"] - logged[0]) for k, v in running.items()}
            running.clear()
            logged[0] = state["step"]
            log(f"step {state['step']}/{settings.steps} samples {state['samples']} lr "
                f"{learning_rate(state['step'], settings):.2e} total {avg['total']:.4f} chamfer "
                f"{avg['chamfer']:.5f} corr {avg['corr']:.4f} entropy {avg['entropy']:.3f} "
                f"deform {avg['deform']:.4f}")

    with channels_last(net):
        run_steps(ckpt, settings.steps, step, max_seconds=max_seconds,
                  save_every_s=save_every_s)
    return net, TrainState(**state), settings


def checkpoint_network(saved: dict | None) -> tuple[DeformNetConfig, dict | None]:
    """The network configuration of a loaded DeformNet checkpoint (the light one for None, a
    run not started yet), and what it was grown from (:mod:`spdpose.train.grow`; None if it was
    not).
    """
    if saved is None:
        return LITE_CONFIG, None
    return DeformNetConfig.from_dict(saved["config"]), saved.get("grown_from")


def training_facts(state: TrainState, settings: TrainSettings, n_instances: int,
                   grown_from: dict | None = None) -> str:
    """JSON for the exported model's metadata: how long and on how much it was trained (and,
    for a grown network, from which configuration at which step).
    """
    facts = {"steps": state.step, "samples_seen": state.samples,
             "train_seconds": round(state.seconds, 1), "instances": n_instances,
             "precision_steps": state.precision_steps, "settings": asdict(settings)}
    if grown_from is not None:
        facts["grown_from"] = grown_from
    return json.dumps(facts)
