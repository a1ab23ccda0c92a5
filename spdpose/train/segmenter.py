"""The light RGB-D segmenter: a small encoder-decoder, its training data and loop, and export.

The network sees the frame at half resolution (:class:`spdpose.detect.rgbd.RgbdInputSpec`)
and predicts, per pixel, background or one of the six categories and whether the pixel lies on
an instance's boundary; :mod:`spdpose.detect.rgbd` turns that into instances. Trained with
cross-entropy (categories) plus weighted binary cross-entropy (boundaries) on ``spdpose synth``
scenes, whose masks give both targets.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn
from torch.nn import functional as F  # noqa: N812 - the usual alias

from spdpose.categories import CATEGORIES
from spdpose.detect.rgbd import (
    CONTRACT_VERSION,
    INPUT_NAME,
    KIND,
    OUTPUT_NAMES,
    RgbdInputSpec,
    encode_input,
    resize_frame,
)
from spdpose.errors import InputError
from spdpose.io.images import read_depth, read_rgb
from spdpose.io.nocs_files import read_instance_mask
from spdpose.train.checkpoint import Checkpoint, log_settings_changes, run_steps
from spdpose.train.deformnet_data import map_frames, open_cache, save_cache, scene_stems
from spdpose.train.init_from import start_from_onnx
from spdpose.train.onnx_export import export_verified
from spdpose.train.precision import autocast, channels_last, check_precision, image_layout

CACHE_VERSION = 1


def _conv(c_in: int, c_out: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride, padding=dilation, dilation=dilation,
                                   bias=False), nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


@dataclass(frozen=True)
class SegNetConfig:
    """Channel widths of :class:`RgbdSegNet` (stored in the checkpoint as ``config``; files
    written before it was kept hold the default).

    Attributes:
        widths: output channels of the encoder stages at strides 2, 4, 8 and 16.
        decoder: channels of the last decoder stage, which the two heads read.
    """

    widths: tuple[int, int, int, int] = (24, 32, 64, 96)
    decoder: int = 16

    def to_dict(self) -> dict:
        """Plain containers, for the checkpoint and JSON."""
        return {"widths": list(self.widths), "decoder": self.decoder}

    @staticmethod
    def from_dict(d: dict) -> SegNetConfig:
        """The inverse of :meth:`to_dict`."""
        return SegNetConfig(tuple(int(w) for w in d["widths"]), int(d["decoder"]))


#: The bundled segmenter's widths.
SEG_CONFIG = SegNetConfig()


def segnet_config(saved: dict) -> SegNetConfig:
    """The network configuration of a loaded segmenter training checkpoint."""
    return SegNetConfig.from_dict(saved["config"]) if "config" in saved else SEG_CONFIG


def checkpoint_segnet(saved: dict | None) -> tuple[SegNetConfig, dict | None]:
    """The network configuration of a loaded segmenter checkpoint (the bundled widths for None,
    a run not started yet), and what it was widened from (:mod:`spdpose.train.grow_segmenter`;
    None if it was not).
    """
    if saved is None:
        return SEG_CONFIG, None
    return segnet_config(saved), saved.get("grown_from")


class RgbdSegNet(nn.Module):
    """Encoder (strides 2, 4, 8, 16; the last stage dilated) and a decoder with skip
    connections back to stride 2, then heads upsampled to the input size.

    Input (B, 5, h, w) with h, w multiples of 16; outputs class logits (B, 1 + n_cat, h, w)
    and boundary logits (B, 1, h, w).
    """

    def __init__(self, n_cat: int = 6, cfg: SegNetConfig = SEG_CONFIG):
        super().__init__()
        w1, w2, w3, w4 = cfg.widths
        d = cfg.decoder
        self.enc1 = _conv(5, w1, 2)
        self.enc2 = _conv(w1, w2, 2)
        self.enc3 = nn.Sequential(_conv(w2, w3, 2), _conv(w3, w3))
        self.enc4 = nn.Sequential(_conv(w3, w4, 2), _conv(w4, w4, dilation=2),
                                  _conv(w4, w4, dilation=4))
        self.dec3 = _conv(w4 + w3, w3)
        self.dec2 = _conv(w3 + w2, w2)
        self.dec1 = nn.Sequential(nn.Conv2d(w2 + w1, d, 1, bias=False), nn.BatchNorm2d(d),
                                  nn.ReLU(inplace=True), _conv(d, d))
        self.classes = nn.Conv2d(d, n_cat + 1, 1)
        self.boundary = nn.Conv2d(d, 1, 1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:  # noqa: D102
        e1 = self.enc1(x)
        e2 = self.enc2(e1)
        e3 = self.enc3(e2)
        e4 = self.enc4(e3)

        def up(a: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
            a = F.interpolate(a, size=skip.shape[2:], mode="bilinear", align_corners=False)
            return torch.cat([a, skip], dim=1)

        d = self.dec1(up(self.dec2(up(self.dec3(up(e4, e3)), e2)), e1))
        size = x.shape[2:]
        return (F.interpolate(self.classes(d), size=size, mode="bilinear", align_corners=False),
                F.interpolate(self.boundary(d), size=size, mode="bilinear", align_corners=False))


def _frame_targets(args) -> tuple[tuple[np.ndarray, ...] | None, str | None]:
    """One frame at the network's resolution: (RGB, depth, class and boundary targets), None;
    or None and the reason for a frame whose images cannot be used (as in
    :func:`spdpose.train.deformnet_data.build_instances`).
    """
    folder, stem, spec = args
    folder = Path(folder)
    label = json.loads((folder / f"{stem}_label.json").read_text(encoding="utf-8"))
    try:
        rgb = read_rgb(folder / f"{stem}_color.png")
        depth = read_depth(folder / f"{stem}_depth.png").metres
        ids = read_instance_mask(folder / f"{stem}_mask.png")
    except InputError as err:
        return None, str(err)
    small_rgb, small_d = resize_frame(rgb, depth, spec)
    h, w = small_d.shape
    small_ids = cv2.resize(ids.astype(np.uint16), (w, h), interpolation=cv2.INTER_NEAREST)
    cls = np.zeros((h, w), np.uint8)
    labelled = np.zeros((h, w), bool)
    for inst in label["instances"]:
        m = small_ids == int(inst["instance_id"])
        cls[m] = int(inst["class_id"])
        labelled |= m
    # Boundary: labelled pixels with a different id (another instance or not labelled) among
    # their 3x3 neighbours.
    kernel = np.ones((3, 3), np.uint8)
    lab = np.where(labelled, small_ids, 0).astype(np.uint16)
    differs = cv2.dilate(lab, kernel) != cv2.erode(lab, kernel)
    boundary = (differs & labelled).astype(np.uint8)
    return (small_rgb, small_d.astype(np.float16), cls, boundary), None


@dataclass
class SegFrames:
    """Frames at the network's resolution (N, h, w, ...)."""

    rgb: np.ndarray
    depth: np.ndarray
    classes: np.ndarray
    boundary: np.ndarray


def build_frames(folders: list[Path], cache: Path, spec: RgbdInputSpec, *, workers: int = 1,
                 log=None) -> SegFrames:
    """Resize every labelled frame of the folders once into ``cache`` (or load it)."""
    stems = [(f, s) for f in folders for s in scene_stems(f)]
    if not stems:
        raise InputError(folders[0] if folders else None, "no labelled frames (*_label.json)")
    key = {"version": CACHE_VERSION, "spec": asdict(spec),
           "frames": [f"{f.resolve()}/{s}" for f, s in stems]}
    names = ("rgb", "depth", "classes", "boundary")
    cached = open_cache(cache, key, names, log)
    if cached is not None:
        return SegFrames(*(cached[n] for n in names))
    parts, skipped = map_frames(_frame_targets, [(str(f), s, spec) for f, s in stems],
                                workers=workers, log=log,
                                progress=lambda n, _: f"resized {n}/{len(stems)} frames")
    if not parts:
        raise InputError(folders[0], "no frame could be read")
    if len({p[0].shape for p in parts}) != 1:
        raise InputError(folders[0], "the frames do not all have the same size")
    frames = SegFrames(*(np.stack([p[i] for p in parts]) for i in range(4)))
    save_cache(cache, {n: getattr(frames, n) for n in names},
               {"key": key, "frames": len(parts), "skipped_frames": skipped})
    return frames


@dataclass
class SegSettings:
    """Knobs of a segmenter training run (stored in the checkpoint).

    ``class_balance`` is the exponent ``a`` of the category cross-entropy's class weights
    ``f_c ** -a`` (``f_c`` the class's share of the training pixels; see :func:`class_weights`):
    0 leaves the loss unweighted, 0.5 weighs by the inverse square root of the frequency.
    """

    steps: int = 2000
    batch: int = 8
    lr: float = 2e-3
    seed: int = 0
    boundary_weight: float = 1.0
    boundary_pos_weight: float = 4.0
    colour_jitter: float = 0.2
    crop: tuple[int, int] = (144, 192)
    class_balance: float = 0.0


def class_weights(classes: np.ndarray, n_classes: int, exponent: float) -> np.ndarray:
    """Cross-entropy weights ``f_c ** -exponent``, scaled so that their pixel-weighted mean
    ``sum_c f_c w_c`` is 1 (the loss keeps its scale while rare classes count more).

    Args:
        classes: (N, h, w) uint8 class maps (0 background, 1..n_classes-1 categories); other
            values are ignored.
        n_classes: 1 + the number of categories.
        exponent: 0 gives all ones; 0.5 the inverse square root of the frequencies.

    Returns:
        (n_classes,) float32; a class absent from ``classes`` gets the largest weight present.
    """
    counts = np.zeros(n_classes, np.float64)
    for frame in classes:  # frame by frame: a cache of 10 000 frames is several GB
        counts += np.bincount(frame.ravel(), minlength=256)[:n_classes]
    if counts.sum() == 0:
        raise ValueError("no labelled pixels to weigh the classes by")
    freq = counts / counts.sum()
    present = freq > 0
    w = np.zeros(n_classes, np.float64)
    w[present] = freq[present] ** -float(exponent)
    w /= (freq * w).sum()
    w[~present] = w[present].max()
    return w.astype(np.float32)


def make_seg_batch(frames: SegFrames, idx: np.ndarray, spec: RgbdInputSpec,
                   settings: SegSettings, rng: np.random.Generator):
    """Inputs (B, 5, hp, wp) and targets (B, hp, wp) int64 / float32: random crops of
    ``settings.crop`` px (the network is fully convolutional; crops cost a fraction of whole
    frames), colour jitter and horizontal flips. Padding is ignored by the losses (class -1,
    boundary weight 0). The relative depth channel uses the whole frame's median, as at
    inference.
    """
    xs, cls_t, bnd_t, wts = [], [], [], []
    j = settings.colour_jitter
    for i in idx:
        rgb = frames.rgb[i].astype(np.float32)
        gain, contrast = rng.uniform(1 - j, 1 + j, 2)
        mean = rgb.mean()
        rgb = np.clip((rgb - mean) * contrast + mean * gain, 0, 255).astype(np.uint8)
        depth = frames.depth[i].astype(np.float32)
        cls = frames.classes[i].astype(np.int64)
        bnd = frames.boundary[i].astype(np.float32)
        if rng.random() < 0.5:
            rgb, depth, cls, bnd = rgb[:, ::-1], depth[:, ::-1], cls[:, ::-1], bnd[:, ::-1]
        x = encode_input(np.ascontiguousarray(rgb), np.ascontiguousarray(depth), spec)
        h, w = cls.shape
        ct = np.full(x.shape[1:], -1, np.int64)
        ct[:h, :w] = cls
        bt = np.zeros(x.shape[1:], np.float32)
        bt[:h, :w] = bnd
        wt = np.zeros(x.shape[1:], np.float32)
        wt[:h, :w] = 1.0
        ch, cw = min(settings.crop[0], x.shape[1]), min(settings.crop[1], x.shape[2])
        y0 = int(rng.integers(0, x.shape[1] - ch + 1))
        x0 = int(rng.integers(0, x.shape[2] - cw + 1))
        rows, cols = slice(y0, y0 + ch), slice(x0, x0 + cw)
        x, ct, bt, wt = x[:, rows, cols], ct[rows, cols], bt[rows, cols], wt[rows, cols]
        xs.append(x)
        cls_t.append(ct)
        bnd_t.append(bt)
        wts.append(wt)
    return (torch.from_numpy(np.stack(xs)), torch.from_numpy(np.stack(cls_t)),
            torch.from_numpy(np.stack(bnd_t)), torch.from_numpy(np.stack(wts)))


def segmenter_losses(net: RgbdSegNet, batch: tuple[torch.Tensor, ...], settings: SegSettings,
                     weight: torch.Tensor | None, precision: str = "fp32", *,
                     nhwc: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """The class and boundary losses of a :func:`make_seg_batch` batch.

    The network runs in ``precision`` (:mod:`spdpose.train.precision`) on the input in the
    layout ``nhwc`` says (:func:`~spdpose.train.precision.image_layout`); the losses
    are taken in float32.

    Args:
        batch: input (B, 5, h, w), class targets (B, h, w) (-1: ignored), boundary targets
            (B, h, w) and their weights (B, h, w).
        weight: per-class weights of the cross-entropy (:func:`class_weights`) or None.
    """
    x, cls_t, bnd_t, wt = batch
    with autocast(precision):
        cls_logits, bnd_logits = net(image_layout(x, nhwc))
    loss_cls = F.cross_entropy(cls_logits.float(), cls_t, weight=weight, ignore_index=-1)
    per = F.binary_cross_entropy_with_logits(
        bnd_logits[:, 0].float(), bnd_t, reduction="none",
        pos_weight=torch.tensor(settings.boundary_pos_weight))
    return loss_cls, (per * wt).sum() / wt.sum()


def train_segmenter(frames: SegFrames, checkpoint: Path, spec: RgbdInputSpec, *,
                    settings: SegSettings, cfg: SegNetConfig = SEG_CONFIG, threads: int = 0,
                    precision: str = "fp32", max_seconds: float | None = None,
                    save_every_s: float = 300.0, log=None, saved: dict | None = None,
                    init_from: Path | None = None) -> tuple[RgbdSegNet, dict]:
    """Train (or resume) the segmenter; returns the network and the run's state.

    ``precision`` is ``fp32`` or ``bf16`` (:mod:`spdpose.train.precision`), for this call.
    ``cfg`` must be the checkpoint's own (:func:`checkpoint_segnet`; a widened one comes from
    ``spdpose train grow``). A checkpoint's ``grown_from`` is kept in every later save.
    ``saved`` is ``checkpoint`` as the caller loaded it already
    (:func:`spdpose.train.checkpoint.read_checkpoint`), so that it is read once. A resumed run
    trains with this call's ``settings`` (a stop may change them, e.g. ``class_balance``), and
    logs those that differ from the checkpoint's. ``init_from``: a segmenter ONNX file of this
    configuration whose weights a new run starts from (:mod:`spdpose.train.init_from`).

    Raises:
        ValueError: the checkpoint holds a network of another configuration.
    """
    check_precision(precision)
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(settings.seed)
    net = RgbdSegNet(len(CATEGORIES), cfg)
    opt = torch.optim.Adam(net.parameters(), lr=settings.lr)

    def same_network(saved: dict) -> None:
        if segnet_config(saved) != cfg:
            raise ValueError(f"{checkpoint}: checkpoint of another network configuration")

    ckpt = Checkpoint(checkpoint, net, opt, {"settings": asdict(settings), "spec": asdict(spec),
                                             "config": cfg.to_dict()}, check=same_network,
                      saved=saved)
    if "grown_from" in ckpt.saved:
        ckpt.extra["grown_from"] = ckpt.saved["grown_from"]
    start_from_onnx(ckpt, init_from, segmenter_trace(), log)
    log_settings_changes(log, ckpt.saved.get("settings", {}), asdict(settings), kept=False)
    state = ckpt.state
    weight = None
    if settings.class_balance:
        weight = torch.from_numpy(class_weights(frames.classes, len(CATEGORIES) + 1,
                                                settings.class_balance))
        if log is not None:
            log("class weights " + " ".join(f"{w:.3f}" for w in weight.tolist()))
    net.train()
    running = [0.0, 0.0, state["step"]]  # loss sums, step of the last log line

    def step() -> None:
        rng = np.random.default_rng([settings.seed, state["step"]])
        idx = rng.choice(len(frames.rgb), size=settings.batch, replace=False)
        x, cls_t, bnd_t, wt = make_seg_batch(frames, idx, spec, settings, rng)
        t = min(state["step"] / settings.steps, 1.0)
        for group in opt.param_groups:
            group["lr"] = settings.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * t)))
        loss_cls, loss_bnd = segmenter_losses(net, (x, cls_t, bnd_t, wt), settings, weight,
                                              precision)
        loss = loss_cls + settings.boundary_weight * loss_bnd
        opt.zero_grad()
        loss.backward()
        opt.step()
        ckpt.advance(len(idx), precision)
        running[0] += loss_cls.item()
        running[1] += loss_bnd.item()
        if log is not None and state["step"] % 25 == 0:
            n = state["step"] - running[2]
            log(f"step {state['step']}/{settings.steps} classes {running[0] / n:.4f} "
                f"boundary {running[1] / n:.4f}")
            running[:] = [0.0, 0.0, state["step"]]

    with channels_last(net):
        run_steps(ckpt, settings.steps, step, max_seconds=max_seconds,
                  save_every_s=save_every_s)
    return net, state


def export_segmenter(net: RgbdSegNet, out: Path, spec: RgbdInputSpec, *, name: str,
                     training: dict | None = None, min_area: int = 20) -> float:
    """Export to ONNX with the contract metadata (dynamic h, w), verify against PyTorch on a
    frame-sized input, and move into place; returns the largest difference.
    """
    meta = {"spdpose.kind": KIND, "spdpose.contract": str(CONTRACT_VERSION),
            "spdpose.name": name, "spdpose.categories": json.dumps(list(CATEGORIES)),
            "spdpose.input_scale": repr(spec.input_scale), "spdpose.stride": str(spec.stride),
            "spdpose.depth_unit_m": repr(spec.depth_unit_m), "spdpose.min_area": str(min_area),
            "spdpose.description": "light RGB-D segmenter trained by spdpose on synthetic "
            "scenes"}
    if training is not None:
        meta["spdpose.training"] = json.dumps(training)
    trace = segmenter_trace()
    return max(export_verified(
        net, out, trace.pop("example"),
        (np.random.default_rng(1).normal(0, 1, (1, 5, 192, 256)).astype(np.float32),),
        **trace, metadata=meta))


def segmenter_trace() -> dict:
    """The trace arguments of the segmenter's export (:func:`export_segmenter` and
    :func:`spdpose.train.init_from.load_onnx_weights` use the same).
    """
    hw = {2: "h", 3: "w"}
    return {"example": (np.random.default_rng(0).normal(0, 1, (1, 5, 240, 320))
                        .astype(np.float32),),
            "input_names": [INPUT_NAME], "output_names": list(OUTPUT_NAMES),
            "dynamic_axes": {INPUT_NAME: hw, OUTPUT_NAMES[0]: hw, OUTPUT_NAMES[1]: hw},
            "opset": 17}
