"""The light instance classifier (:mod:`spdpose.detect.classifier`): its network, training
batches and loop, and export.

It trains on the DeformNet's instance cache (:func:`spdpose.train.deformnet_data.build_instances`:
every labelled instance of the scenes, cut with the inference window and crop rules), so the two
share one cut of the same scenes. Each step draws a fresh random subset of each instance's valid
pixels, which also varies the silhouette the network sees, flips half the crops and jitters the
colour gain; the loss is cross-entropy with label smoothing.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812 - the usual alias

from spdpose.categories import CATEGORIES
from spdpose.detect.classifier import (
    CONTRACT_VERSION,
    INPUT_NAMES,
    KIND,
    OUTPUT_NAME,
    ClassifierSpec,
    encode_instance,
)
from spdpose.pipeline.preprocess import normalise_crop, sample_choose
from spdpose.train.checkpoint import Checkpoint, log_settings_changes, run_steps
from spdpose.train.classifier_data import NO_CATEGORY, ClassifierSet
from spdpose.train.deformnet_data import InstanceSet
from spdpose.train.init_from import start_from_onnx
from spdpose.train.onnx_export import export_verified
from spdpose.train.precision import autocast, channels_last, check_precision, image_layout


def _conv(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, 1, bias=False),
                         nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class InstanceClassifierNet(nn.Module):
    """Four stride-2 stages of two 3x3 convolutions, global average pooling, the metric extent
    appended, and a two-layer head.

    Input (B, 5, S, S) and (B, 3); output (B, n_cat) logits.
    """

    def __init__(self, n_cat: int = 6, widths: tuple[int, int, int, int] = (32, 64, 128, 192)):
        super().__init__()
        layers, c_in = [], 5
        for w in widths:
            layers += [_conv(c_in, w, 2), _conv(w, w)]
            c_in = w
        self.features = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Linear(c_in + 3, 128), nn.ReLU(inplace=True),
                                  nn.Dropout(0.2), nn.Linear(128, n_cat))

    def forward(self, image: torch.Tensor, shape: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return self.head(torch.cat([self.features(image).mean(dim=(2, 3)), shape], dim=1))


@dataclass
class ClassifierSettings:
    """Hyper-parameters of a classifier run (saved in the checkpoint)."""

    steps: int = 4000
    batch: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    label_smoothing: float = 0.05
    colour_gain: float = 0.2
    negative_weight: float = 0.5
    seed: int = 0


def make_classifier_batch(data: InstanceSet | ClassifierSet, idx: np.ndarray, spec: ClassifierSpec,
                          rng: np.random.Generator, *, augment: bool = True,
                          colour_gain: float = 0.2):
    """Encoded instances (B, 5, S, S), extents (B, 3) and categories (B,) int64
    (:data:`~spdpose.train.classifier_data.NO_CATEGORY` for a negative).
    """
    images, shapes = [], []
    for i in idx:
        # a random subset of the distinct cached pixels, or all of them wrapped, as at inference
        keep = sample_choose(np.arange(int(data.counts[i])), spec.n_pts, rng)
        crop = np.asarray(data.crops[i])
        if augment:
            gain = rng.uniform(1 - colour_gain, 1 + colour_gain)
            crop = np.clip(crop.astype(np.float32) * gain, 0, 255).astype(np.uint8)
        image, shape = encode_instance(normalise_crop(crop), data.choose[i][keep],
                                       data.points[i][keep], spec)
        if augment and rng.random() < 0.5:
            image = image[:, :, ::-1]
        images.append(image)
        shapes.append(shape)
    return (torch.from_numpy(np.ascontiguousarray(np.stack(images))),
            torch.from_numpy(np.stack(shapes)),
            torch.from_numpy(np.asarray(data.cat_ids[idx], np.int64)))


def accuracy(net: InstanceClassifierNet, data: InstanceSet | ClassifierSet, spec: ClassifierSpec,
             *, seed: int = 0, batch: int = 128, threshold: float = 0.3
             ) -> tuple[float, np.ndarray, float | None]:
    """Share of the labelled instances given their category, the (n_cat, n_cat) confusion
    counts (rows: truth, columns: prediction), and the share of the negatives whose largest
    probability stays below ``threshold`` (None without negatives), without augmentation.
    """
    rng = np.random.default_rng(seed)
    confusion = np.zeros((len(CATEGORIES), len(CATEGORIES)), np.int64)
    rejected = negatives = 0
    was_training = net.training
    net.eval()
    with torch.no_grad():
        for start in range(0, len(data), batch):
            idx = np.arange(start, min(start + batch, len(data)))
            image, shape, truth = make_classifier_batch(data, idx, spec, rng, augment=False)
            prob = F.softmax(net(image, shape), dim=1)
            pos = truth != NO_CATEGORY
            np.add.at(confusion, (truth[pos].numpy(), prob[pos].argmax(dim=1).numpy()), 1)
            negatives += int((~pos).sum())
            rejected += int((prob[~pos].max(dim=1).values < threshold).sum())
    net.train(was_training)
    return (float(np.trace(confusion) / max(confusion.sum(), 1)), confusion,
            rejected / negatives if negatives else None)


def classifier_loss(net: InstanceClassifierNet, batch: tuple[torch.Tensor, ...],
                    settings: ClassifierSettings, precision: str = "fp32", *,
                    nhwc: bool = True) -> torch.Tensor:
    """The label-smoothed cross-entropy of one batch from :func:`make_classifier_batch`; its
    negatives count ``settings.negative_weight`` times their cross-entropy to equal
    probabilities.

    The network runs in ``precision`` (:mod:`spdpose.train.precision`) on images in the
    layout ``nhwc`` says (:func:`~spdpose.train.precision.image_layout`); the loss is
    taken in float32.
    """
    image, shape, truth = batch
    with autocast(precision):
        logits = net(image_layout(image, nhwc), shape).float()
    pos = truth != NO_CATEGORY
    if bool(pos.all()):
        return F.cross_entropy(logits, truth, label_smoothing=settings.label_smoothing)
    # Negatives: cross-entropy to equal probabilities of all categories (outlier exposure).
    loss = F.cross_entropy(logits[pos], truth[pos], label_smoothing=settings.label_smoothing,
                           reduction="sum") if bool(pos.any()) else logits.new_zeros(())
    uniform = -F.log_softmax(logits[~pos], dim=1).mean(dim=1).sum()
    return (loss + settings.negative_weight * uniform) / len(truth)


def train_classifier(data: InstanceSet | ClassifierSet, checkpoint: Path, spec: ClassifierSpec, *,
                     settings: ClassifierSettings, threads: int = 0, precision: str = "fp32",
                     max_seconds: float | None = None, save_every_s: float = 300.0,
                     log=None, saved: dict | None = None, init_from: Path | None = None
                     ) -> tuple[InstanceClassifierNet, dict]:
    """Train (or resume) the classifier; returns the network and the run's state.

    ``precision`` is ``fp32`` or ``bf16`` (:mod:`spdpose.train.precision`), for this call.
    ``saved`` is ``checkpoint`` as the caller loaded it already
    (:func:`spdpose.train.checkpoint.read_checkpoint`), so that it is read once. A resumed run
    trains with this call's ``settings`` and logs those that differ from the checkpoint's.
    ``init_from``: an instance classifier ONNX file whose weights a new run starts from
    (:mod:`spdpose.train.init_from`).
    """
    check_precision(precision)
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(settings.seed)
    net = InstanceClassifierNet(len(CATEGORIES))
    opt = torch.optim.AdamW(net.parameters(), lr=settings.lr, weight_decay=settings.weight_decay)
    ckpt = Checkpoint(checkpoint, net, opt, {"settings": asdict(settings), "spec": asdict(spec)},
                      saved=saved)
    log_settings_changes(log, ckpt.saved.get("settings", {}), asdict(settings), kept=False)
    start_from_onnx(ckpt, init_from, classifier_trace(spec), log)
    state = ckpt.state
    net.train()
    running = [0.0, state["step"]]  # loss sum, step of the last log line

    def step() -> None:
        rng = np.random.default_rng([settings.seed, state["step"]])
        idx = rng.integers(0, len(data), size=settings.batch)
        batch = make_classifier_batch(data, idx, spec, rng, colour_gain=settings.colour_gain)
        t = min(state["step"] / settings.steps, 1.0)
        for group in opt.param_groups:
            group["lr"] = settings.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * t)))
        loss = classifier_loss(net, batch, settings, precision)
        opt.zero_grad()
        loss.backward()
        opt.step()
        ckpt.advance(len(idx), precision)
        running[0] += loss.item()
        if log is not None and state["step"] % 25 == 0:
            log(f"step {state['step']}/{settings.steps} loss "
                f"{running[0] / (state['step'] - running[1]):.4f}")
            running[:] = [0.0, state["step"]]

    with channels_last(net):
        run_steps(ckpt, settings.steps, step, max_seconds=max_seconds,
                  save_every_s=save_every_s)
    return net, state


def export_classifier(net: InstanceClassifierNet, out: Path, spec: ClassifierSpec, *, name: str,
                      training: dict | None = None) -> float:
    """Export to ONNX with the contract metadata (dynamic batch), verify against PyTorch, and
    move into place; returns the largest difference of the logits.
    """
    rng = np.random.default_rng(0)
    s = spec.crop_size
    meta = {"spdpose.kind": KIND, "spdpose.contract": str(CONTRACT_VERSION),
            "spdpose.name": name, "spdpose.categories": json.dumps(list(CATEGORIES)),
            "spdpose.crop_size": str(spec.crop_size), "spdpose.n_pts": str(spec.n_pts),
            "spdpose.depth_unit_m": repr(spec.depth_unit_m),
            "spdpose.description": "light instance classifier trained by spdpose on synthetic "
            "scenes (refines the RGB-D segmenter's categories)"}
    if training is not None:
        meta["spdpose.training"] = json.dumps(training)
    trace = classifier_trace(spec, rng)  # the check inputs are rng's next draws
    return max(export_verified(
        net, out, trace.pop("example"),
        (rng.normal(0, 1, (3, 5, s, s)).astype(np.float32),
         rng.uniform(0, 2, (3, 3)).astype(np.float32)),
        **trace, metadata=meta))


def classifier_trace(spec: ClassifierSpec, rng: np.random.Generator | None = None) -> dict:
    """The trace arguments of the classifier's export (:func:`export_classifier` and
    :func:`spdpose.train.init_from.load_onnx_weights` use the same); the example is drawn from
    ``rng`` (default: seeded with 0, as the export draws it).
    """
    rng = np.random.default_rng(0) if rng is None else rng
    s = spec.crop_size
    batch = {0: "batch"}
    return {"example": (rng.normal(0, 1, (2, 5, s, s)).astype(np.float32),
                        rng.uniform(0, 2, (2, 3)).astype(np.float32)),
            "input_names": list(INPUT_NAMES), "output_names": [OUTPUT_NAME],
            "dynamic_axes": {INPUT_NAMES[0]: batch, INPUT_NAMES[1]: batch, OUTPUT_NAME: batch},
            "opset": 17}
