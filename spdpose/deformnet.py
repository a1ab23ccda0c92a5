"""The DeformNet ONNX session and its file contract.

A DeformNet file is self-describing: its ``metadata_props`` name the kind, the categories, the
input sizes and carry the shape priors, so one path is all a user passes. See models/README.md.

Inputs (B = instances of one frame):
    points  (B, n_pts, 3) float32  camera-frame metres of the sampled pixels
    img     (B, 3, crop, crop) float32  normalised colour crop
    choose  (B, n_pts) int64  sampled pixels, flat indices into the crop
    cat_id  (B,) int64  category index (NOCS class id - 1)
    prior   (B, nv, 3) float32  the category's shape prior (from the metadata)
Outputs:
    assign_mat  (B, n_pts, nv) float32  assignment logits
    deltas      (B, nv, 3) float32  deformation of the prior
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spdpose.blas_threads import SerialBlas
from spdpose.errors import InputError
from spdpose.onnx_session import open_model

KIND = "deformnet"
CONTRACT_VERSION = 1
INPUT_NAMES = ("points", "img", "choose", "cat_id", "prior")
OUTPUT_NAMES = ("assign_mat", "deltas")
REQUIRED_METADATA = ("spdpose.kind", "spdpose.contract", "spdpose.categories",
                     "spdpose.crop_size", "spdpose.n_pts", "spdpose.nv_prior", "spdpose.priors")


def encode_priors(priors: np.ndarray) -> str:
    """Priors (n_cat, nv, 3) as the metadata string: base64 of little-endian float32."""
    return base64.b64encode(np.ascontiguousarray(priors, dtype="<f4").tobytes()).decode("ascii")


def decode_priors(text: str, n_cat: int, nv: int) -> np.ndarray:
    """Inverse of :func:`encode_priors`; returns (n_cat, nv, 3) float32."""
    raw = base64.b64decode(text.encode("ascii"), validate=True)
    arr = np.frombuffer(raw, dtype="<f4")
    if arr.size != n_cat * nv * 3:
        raise ValueError(f"priors hold {arr.size} numbers, expected {n_cat}x{nv}x3")
    return arr.reshape(n_cat, nv, 3).astype(np.float32)


def contract_metadata(categories: list[str], priors: np.ndarray, *, crop_size: int = 192,
                      n_pts: int = 1024, name: str = "deformnet",
                      description: str = "") -> dict[str, str]:
    """The ``metadata_props`` a DeformNet file must carry (for exporters and tests)."""
    priors = np.asarray(priors)
    if priors.shape[0] != len(categories) or priors.ndim != 3 or priors.shape[2] != 3:
        raise ValueError(f"priors of shape {priors.shape} do not fit {len(categories)} categories")
    return {
        "spdpose.kind": KIND,
        "spdpose.contract": str(CONTRACT_VERSION),
        "spdpose.name": name,
        "spdpose.description": description,
        "spdpose.categories": json.dumps(list(categories)),
        "spdpose.crop_size": str(crop_size),
        "spdpose.n_pts": str(n_pts),
        "spdpose.nv_prior": str(priors.shape[1]),
        "spdpose.priors": encode_priors(priors),
    }


@dataclass(frozen=True)
class DeformOutput:
    """Network results of a batch.

    Attributes:
        nocs: (B, n_pts, 3) float32, NOCS coordinates of the observed points (softmax(A) @ M).
        shape: (B, nv, 3) float32, reconstructed models M = prior + deltas, NOCS units.
    """

    nocs: np.ndarray
    shape: np.ndarray


def assignment_product(logits: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """``softmax(logits, axis=2) @ shape``, overwriting ``logits``.

    Args:
        logits: (B, n_pts, nv) float32 assignment logits; overwritten with exp(logits - max).
        shape: (B, nv, 3) float32 reconstructed shape (prior + deltas).

    Returns:
        (B, n_pts, 3) float32 NOCS coordinates.

    The row sums come out of the same product, as a fourth column of ones, and the division is
    done on the (B, n_pts, 3) result instead of the (B, n_pts, nv) matrix: two passes over the
    largest array of the network fewer than softmax-then-product, and no new array of its size
    (the same values within float32 rounding).
    """
    np.subtract(logits, logits.max(axis=2, keepdims=True), out=logits)
    np.exp(logits, out=logits)
    ones = np.ones(shape.shape[:2] + (1,), dtype=np.float32)
    sums = np.matmul(logits, np.concatenate([shape.astype(np.float32, copy=False), ones], axis=2))
    return sums[..., :3] / sums[..., 3:]


class DeformNetSession:
    """One loaded DeformNet ONNX file.

    Args:
        path: the ``.onnx`` file.
        threads: intra-op threads of onnxruntime (0: its default, all cores).
        device: ``cpu`` or ``cuda`` (onnxruntime-gpu's CUDA provider).
    """

    def __init__(self, path: str | Path, threads: int = 0, *, device: str = "cpu"):
        opened = open_model(path, KIND, "a DeformNet model", threads=threads, device=device)
        self.path, self._session, self.sha256 = opened.path, opened.session, opened.sha256
        self._serial_blas = SerialBlas()
        meta = opened.require_metadata(REQUIRED_METADATA, "DeformNet")
        try:
            contract = int(meta["spdpose.contract"])
            self.categories: list[str] = list(json.loads(meta["spdpose.categories"]))
            self.crop_size = int(meta["spdpose.crop_size"])
            self.n_pts = int(meta["spdpose.n_pts"])
            self.nv_prior = int(meta["spdpose.nv_prior"])
            self.priors = decode_priors(meta["spdpose.priors"], len(self.categories), self.nv_prior)
        except (ValueError, TypeError) as err:
            raise InputError(self.path, f"malformed DeformNet metadata ({err})") from None
        if contract > CONTRACT_VERSION:
            raise InputError(
                self.path, f"DeformNet contract {contract} is newer than this spdpose supports "
                f"({CONTRACT_VERSION}); upgrade spdpose"
            )
        self.name = meta.get("spdpose.name", self.path.stem)
        self.description = meta.get("spdpose.description", "")
        inputs = {i.name for i in self._session.get_inputs()}
        outputs = [o.name for o in self._session.get_outputs()]
        if not set(INPUT_NAMES) <= inputs or not set(OUTPUT_NAMES) <= set(outputs):
            raise InputError(
                self.path, f"DeformNet inputs {sorted(inputs)} / outputs {outputs} do not match "
                f"the contract {list(INPUT_NAMES)} -> {list(OUTPUT_NAMES)}"
            )

    def info(self) -> dict:
        """Model identity for result documents."""
        return {"kind": KIND, "name": self.name, "path": str(self.path), "sha256": self.sha256,
                "categories": self.categories, "crop_size": self.crop_size, "n_pts": self.n_pts,
                "nv_prior": self.nv_prior}

    def category_index(self, category: str) -> int | None:
        """Index of a category in this model, or None when the model does not know it."""
        try:
            return self.categories.index(category)
        except ValueError:
            return None

    def run(self, points: np.ndarray, img: np.ndarray, choose: np.ndarray,
            cat_id: np.ndarray) -> DeformOutput:
        """Run a batch.

        Args:
            points: (B, n_pts, 3) float32, metres.
            img: (B, 3, crop, crop) float32.
            choose: (B, n_pts) int64.
            cat_id: (B,) int64 indices into ``categories``.
        """
        prior = self.priors[cat_id]
        # One BLAS thread for the product below: idle OpenBLAS workers would spin on the cores
        # that the next network run needs (spdpose.blas_threads).
        with self._serial_blas():
            assign, deltas = self._session.run(
                list(OUTPUT_NAMES),
                {"points": np.ascontiguousarray(points, np.float32),
                 "img": np.ascontiguousarray(img, np.float32),
                 "choose": np.ascontiguousarray(choose, np.int64),
                 "cat_id": np.ascontiguousarray(cat_id, np.int64),
                 "prior": prior},
            )
            shape = prior + deltas
            nocs = assignment_product(np.asarray(assign, np.float32), shape)
        return DeformOutput(nocs=nocs, shape=shape)
