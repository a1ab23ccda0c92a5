"""Shape priors as in the paper (section 3.1): a point-cloud autoencoder over the shape
collection; a category's prior is the decoded mean latent code of its instances.

    spdpose train priors SHAPES -o priors.npy

SHAPES is a folder written by ``spdpose synth shapes`` (``shapes.json`` and
``<category>/points.npy``).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from spdpose.categories import CATEGORIES
from spdpose.errors import InputError
from spdpose.io.images import load_npy
from spdpose.train.chamfer import chamfer_numpy, chamfer_torch
from spdpose.train.precision import autocast, check_precision


class PointAutoencoder(nn.Module):
    """PointNet-like encoder (shared MLP + max pool) and a three-layer fully connected decoder.

    Args:
        n_points: points of a decoded shape.
        latent: size of the embedding.
    """

    def __init__(self, n_points: int = 1024, latent: int = 512):
        super().__init__()
        self.n_points = n_points
        self.encoder = nn.Sequential(
            nn.Conv1d(3, 64, 1), nn.ReLU(), nn.Conv1d(64, 128, 1), nn.ReLU(),
            nn.Conv1d(128, 256, 1), nn.ReLU(), nn.Conv1d(256, latent, 1))
        self.decoder = nn.Sequential(
            nn.Linear(latent, 512), nn.ReLU(), nn.Linear(512, 1024), nn.ReLU(),
            nn.Linear(1024, 3 * n_points))

    def encode(self, points: torch.Tensor) -> torch.Tensor:
        """(B, N, 3) -> (B, latent)."""
        return self.encoder(points.transpose(1, 2)).max(dim=2).values

    def decode(self, code: torch.Tensor) -> torch.Tensor:
        """(B, latent) -> (B, n_points, 3)."""
        return self.decoder(code).view(-1, self.n_points, 3)

    def forward(self, points: torch.Tensor) -> torch.Tensor:  # noqa: D102
        return self.decode(self.encode(points))


@dataclass
class PriorReport:
    """Quality of the priors.

    Attributes:
        chamfer_prior: per category, mean Chamfer distance of the prior to its instances.
        chamfer_nearest_to_mean: same for the instance whose code is nearest the mean code.
        chamfer_reconstruction: per category, mean Chamfer of the autoencoder's reconstructions.
        epochs, seconds, n_shapes: training facts.
    """

    chamfer_prior: dict[str, float]
    chamfer_nearest_to_mean: dict[str, float]
    chamfer_reconstruction: dict[str, float]
    epochs: int
    seconds: float
    n_shapes: dict[str, int]

    def to_dict(self) -> dict:  # noqa: D102
        return dict(self.__dict__)


def load_collection(folder: str | Path) -> dict[str, np.ndarray]:
    """Surface points per category, (N, P, 3) float32, from a ``spdpose synth shapes`` folder."""
    folder = Path(folder)
    index = folder / "shapes.json"
    if not index.is_file():
        raise InputError(folder, "not a shape collection (no shapes.json; make one with "
                         "spdpose synth shapes)")
    out = {}
    for cat in CATEGORIES:
        path = folder / cat / "points.npy"
        if not path.is_file():
            raise InputError(folder, f"the collection has no {cat} shapes ({path} missing)")
        pts = load_npy(path)
        if pts.ndim != 3 or pts.shape[2] != 3 or len(pts) < 2:
            raise InputError(path, f"expected (N >= 2, P, 3) points, got {pts.shape}")
        out[cat] = pts.astype(np.float32)
    return out


def subsample_shapes(pts: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(B, P, 3) -> (B, n, 3), a random subset of each shape's points."""
    idx = np.stack([rng.choice(pts.shape[1], n, replace=pts.shape[1] < n) for _ in range(len(pts))])
    return np.take_along_axis(pts, idx[:, :, None], axis=1)


def priors_loss(model: PointAutoencoder, points: torch.Tensor,
                precision: str = "fp32") -> torch.Tensor:
    """Mean Chamfer distance between ``points`` (B, N, 3) and their reconstructions.

    The autoencoder runs in ``precision`` (:mod:`spdpose.train.precision`); the Chamfer
    distance is taken in float32.
    """
    with autocast(precision):
        decoded = model(points)
    return chamfer_torch(decoded.float(), points).mean()


def train_priors(shapes: str | Path, out: str | Path, *, epochs: int = 150, batch: int = 32,
                 lr: float = 1e-3, n_points: int = 1024, seed: int = 0,
                 checkpoint: str | Path | None = None, precision: str = "fp32",
                 threads: int = 0, log=None) -> PriorReport:
    """Train the autoencoder on all categories and write the priors (6, n_points, 3) float32.

    Args:
        shapes: a ``spdpose synth shapes`` folder.
        out: the priors ``.npy`` to write; the report goes beside it as ``.json``.
        checkpoint: resume from / save to this file (every epoch).
        precision: ``fp32`` or ``bf16`` training arithmetic, for this call (the priors and
            the report are always decoded in float32).
        threads: PyTorch threads (0: its default).
        log: callable taking a line of progress text.

    Raises:
        ValueError: ``precision`` is unknown.
    """
    check_precision(precision)
    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    data = load_collection(shapes)
    all_pts = np.concatenate([data[c] for c in CATEGORIES])
    model = PointAutoencoder(n_points)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    start_epoch, spent = 0, 0.0
    if checkpoint is not None and Path(checkpoint).is_file():
        state = torch.load(checkpoint, weights_only=True)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        start_epoch, spent = int(state["epoch"]), float(state["seconds"])
        rng = np.random.default_rng([seed, start_epoch])
    t0 = time.perf_counter()
    for epoch in range(start_epoch, epochs):
        order = rng.permutation(len(all_pts))
        total = 0.0
        for k in range(0, len(order), batch):
            x = torch.from_numpy(subsample_shapes(all_pts[order[k:k + batch]], n_points, rng))
            loss = priors_loss(model, x, precision)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(x)
        if log is not None:
            log(f"epoch {epoch + 1}/{epochs} chamfer {total / len(order):.6f}")
        if checkpoint is not None:
            torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(),
                        "epoch": epoch + 1, "seconds": spent + time.perf_counter() - t0},
                       checkpoint)
    seconds = spent + time.perf_counter() - t0
    priors, rep = _priors_and_report(model, data, n_points, rng)
    out = Path(out)
    np.save(out, priors.astype(np.float32), allow_pickle=False)
    report = PriorReport(*rep, epochs=epochs, seconds=seconds,
                         n_shapes={c: int(len(data[c])) for c in CATEGORIES})
    out.with_suffix(".json").write_text(json.dumps(report.to_dict(), indent=2) + "\n")
    return report


def _priors_and_report(model: PointAutoencoder, data: dict[str, np.ndarray], n_points: int,
                       rng: np.random.Generator):
    model.eval()
    priors, c_prior, c_near, c_rec = [], {}, {}, {}
    with torch.no_grad():
        for cat in CATEGORIES:
            pts = subsample_shapes(data[cat], n_points, rng)
            x = torch.from_numpy(pts)
            codes = model.encode(x)
            mean = codes.mean(dim=0, keepdim=True)
            prior = model.decode(mean)[0].numpy()
            nearest = int(torch.argmin(((codes - mean) ** 2).sum(dim=1)))
            rec = model.decode(codes).numpy()
            priors.append(prior)
            c_prior[cat] = float(np.mean([chamfer_numpy(prior, p) for p in pts]))
            c_near[cat] = float(np.mean([chamfer_numpy(pts[nearest], p)
                                         for i, p in enumerate(pts) if i != nearest]))
            c_rec[cat] = float(np.mean([chamfer_numpy(r, p) for r, p in zip(rec, pts, strict=True)]))
    return np.stack(priors), (c_prior, c_near, c_rec)
