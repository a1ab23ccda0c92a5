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

spdpose runs each file with ``softmax(assign_mat) @ (prior + deltas)`` appended to its graph
(:func:`append_nocs_outputs`), so that onnxruntime, not numpy, makes the NOCS coordinates; the
file itself keeps the contract above.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from spdpose.errors import InputError
from spdpose.runtime.blas_threads import SerialBlas
from spdpose.runtime.onnx_session import open_model

KIND = "deformnet"
CONTRACT_VERSION = 1
INPUT_NAMES = ("points", "img", "choose", "cat_id", "prior")
OUTPUT_NAMES = ("assign_mat", "deltas")
#: The outputs :func:`append_nocs_outputs` adds: the NOCS coordinates (B, n_pts, 3) and the
#: reconstruction prior + deltas (B, nv, 3).
APPENDED_OUTPUTS = ("spdpose_nocs", "spdpose_shape")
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


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        low, value = value & 0x7F, value >> 7
        out.append(low | (0x80 if value else 0))
        if not value:
            return bytes(out)


def _field(number: int, payload: bytes | str | int) -> bytes:
    """One protobuf field: a varint for an int, length-delimited for bytes or text."""
    if isinstance(payload, int):
        return _varint(number << 3) + _varint(payload)
    raw = payload.encode() if isinstance(payload, str) else payload
    return _varint(number << 3 | 2) + _varint(len(raw)) + raw


def _node(op_type: str, inputs: list[str], output: str, *, axis: int | None = None) -> bytes:
    """An ONNX ``NodeProto`` (inputs 1, output 2, name 3, op_type 4, attribute 5)."""
    body = b"".join(_field(1, name) for name in inputs) + _field(2, output)
    body += _field(3, f"{output}_{op_type.lower()}") + _field(4, op_type)
    if axis is not None:  # AttributeProto: name 1, i 3, type 20 (INT = 2)
        body += _field(5, _field(1, "axis") + _field(3, axis) + _field(20, 2))
    return body


def _float_output(name: str) -> bytes:
    """An ONNX ``ValueInfoProto`` (name 1, type 2) of a float32 (B, N, 3) tensor: TypeProto
    tensor_type 1, elem_type 1 = FLOAT, shape 2 of three dims (two unnamed, one dim_value 3).
    """
    dims = _field(1, b"") * 2 + _field(1, _field(1, 3))
    return _field(1, name) + _field(2, _field(1, _field(1, 1) + _field(2, dims)))


def append_nocs_outputs(model: bytes) -> bytes:
    """A DeformNet graph that also outputs the NOCS coordinates and the reconstruction.

    Adds ``spdpose_shape = prior + deltas`` and
    ``spdpose_nocs = Softmax(assign_mat, axis=2) @ spdpose_shape`` (:data:`APPENDED_OUTPUTS`)
    to the graph and keeps its outputs. onnxruntime's fused, multi-threaded softmax and product
    are faster than numpy's, and the (B, n_pts, nv) logits then never leave the session
    (BENCHMARKS.md, "The softmax in the graph").

    The edit is made on the serialised bytes, without parsing them: protobuf merges a repeated
    occurrence of a singular message field into the first, so a second ``ModelProto.graph``
    (field 7) holding only nodes (``GraphProto`` field 1) and outputs (field 12) appends them
    to the file's graph. (Parsing with the ``onnx`` package would add its import, about 0.7 s
    here, to every command.) A graph without the contract's names fails to load, and
    :func:`~spdpose.runtime.onnx_session.open_model` then runs the file unedited.

    Args:
        model: a serialised ONNX DeformNet with the contract's inputs and outputs.
    """
    nocs, shape = APPENDED_OUTPUTS
    # Softmax over axis 2 is the last axis in every opset (before 13 it flattens the leading
    # axes into rows, which for a 3-D tensor is the same).
    prob = "spdpose_assign_prob"
    graph = (_field(1, _node("Add", ["prior", "deltas"], shape))
             + _field(1, _node("Softmax", ["assign_mat"], prob, axis=2))
             + _field(1, _node("MatMul", [prob, shape], nocs))
             + _field(12, _float_output(nocs)) + _field(12, _float_output(shape)))
    return model + _field(7, graph)


class DeformNetSession:
    """One loaded DeformNet ONNX file.

    Args:
        path: the ``.onnx`` file.
        threads: intra-op threads of onnxruntime (0: its default, all cores).
        device: ``cpu`` or ``cuda`` (onnxruntime-gpu's CUDA provider).
        nocs_in_graph: compute ``softmax(assign_mat) @ (prior + deltas)`` inside the session
            (:func:`append_nocs_outputs`; the default) instead of in numpy
            (:func:`assignment_product`). The same values within float32 rounding; a graph
            that cannot take the appended outputs runs the numpy way
            (:attr:`nocs_in_graph` says which).
    """

    def __init__(self, path: str | Path, threads: int = 0, *, device: str = "cpu",
                 nocs_in_graph: bool = True):
        opened = open_model(path, KIND, "a DeformNet model", threads=threads, device=device,
                            edit=append_nocs_outputs if nocs_in_graph else None)
        self.path, self._session, self.sha256 = opened.path, opened.session, opened.sha256
        #: Whether :meth:`run` takes the NOCS coordinates from the session (see above).
        self.nocs_in_graph = opened.edited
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
        feed = {"points": np.ascontiguousarray(points, np.float32),
                "img": np.ascontiguousarray(img, np.float32),
                "choose": np.ascontiguousarray(choose, np.int64),
                "cat_id": np.ascontiguousarray(cat_id, np.int64),
                "prior": prior}
        if self.nocs_in_graph:
            nocs, shape = self._session.run(list(APPENDED_OUTPUTS), feed)
            return DeformOutput(nocs=nocs, shape=shape)
        # One BLAS thread for the product below: idle OpenBLAS workers would spin on the cores
        # that the next network run needs (spdpose.runtime.blas_threads).
        with self._serial_blas():
            assign, deltas = self._session.run(list(OUTPUT_NAMES), feed)
            shape = prior + deltas
            nocs = assignment_product(np.asarray(assign, np.float32), shape)
        return DeformOutput(nocs=nocs, shape=shape)
