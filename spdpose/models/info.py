"""What a model file is: kind, categories, sizes, opset, parameters and compute per instance."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from spdpose.errors import InputError
from spdpose.io.outputs import write_files_atomically


@dataclass
class ModelInfo:
    """Facts about one ONNX model file.

    Attributes:
        path: the file.
        kind: ``deformnet``, ``segmenter``, ``segmenter-rgbd``, ``instance-classifier`` or
            ``unknown`` (no spdpose metadata).
        name: the model's name.
        categories: categories it handles.
        opset: default-domain opset.
        n_params: parameters (elements of the initializers).
        gflop: multiply-adds x 2 of one instance (batch 1), in GFLOP, counting Conv, MatMul and
            Gemm; None when shapes could not be inferred.
        sizes: input sizes from the metadata (crop_size, n_pts, nv_prior).
        metadata: the metadata entries, those of 200 characters or more (the priors, the
            training record) summarised by their length.
        training: the ``spdpose.training`` record of a file spdpose trained, parsed ({} when
            there is none).
    """

    path: Path
    kind: str
    name: str
    categories: list[str]
    opset: int
    n_params: int
    gflop: float | None
    sizes: dict = field(default_factory=dict)
    metadata: dict = field(default_factory=dict)
    training: dict = field(default_factory=dict)

    @property
    def gflop_unit(self) -> str:
        """What :attr:`gflop` is counted for: ``frame`` (a 640x480 frame, the RGB-D segmenter,
        which runs once per frame) or ``instance``.
        """
        return "frame" if self.kind == "segmenter-rgbd" else "instance"

    def to_dict(self) -> dict:
        """Plain dict for JSON output (the GFLOP as ``gflop_per_frame`` or
        ``gflop_per_instance``, by :attr:`gflop_unit`).
        """
        return {"path": str(self.path), "kind": self.kind, "name": self.name,
                "categories": self.categories, "opset": self.opset, "n_params": self.n_params,
                f"gflop_per_{self.gflop_unit}": self.gflop, "sizes": self.sizes,
                "metadata": self.metadata, "training": self.training}

    def training_summary(self) -> str | None:
        """``"111,500 steps, 1,784,000 samples, 20.7 h of training"`` (the trainers name these
        differently), with what a grown network was grown from; None without a record.
        """
        t = self.training
        steps = t.get("steps", t.get("step"))
        samples = t.get("samples_seen", t.get("samples"))
        seconds = t.get("train_seconds", t.get("seconds"))
        if not isinstance(steps, int):
            return None
        parts = [f"{steps:,} steps"]
        if isinstance(samples, int):
            parts.append(f"{samples:,} samples")
        if isinstance(seconds, int | float):
            parts.append(f"{seconds / 3600:.1f} h of training")
        grown = t.get("grown_from")
        if isinstance(grown, dict) and isinstance(grown.get("step"), int):
            # (a widened segmenter's old configuration has a decoder width; a DeformNet's not)
            what = "widened" if "decoder" in (grown.get("config") or {}) else "backbone grown"
            parts.append(f"{what} at step {grown['step']:,}")
        return ", ".join(parts)


def _dims(value_info) -> list[int] | None:
    """Static dims; an unknown leading dim is the batch and counts as 1 (shape inference loses
    it after data-dependent ops such as Gather).
    """
    dims = []
    for k, d in enumerate(value_info.type.tensor_type.shape.dim):
        if d.HasField("dim_value"):
            dims.append(int(d.dim_value))
        elif k == 0:
            dims.append(1)
        else:
            return None
    return dims or None


def count_flops(model, fixed_dims: dict[str, int] | None = None) -> float | None:
    """2 x multiply-adds of Conv, ConvTranspose, MatMul and Gemm nodes, with every symbolic
    input dimension set to 1 (or to ``fixed_dims[name]``). None when a shape stays unknown.
    """
    import onnx
    from onnx import shape_inference

    m = onnx.ModelProto()
    m.CopyFrom(model)
    for inp in m.graph.input:
        for d in inp.type.tensor_type.shape.dim:
            if not d.HasField("dim_value"):
                value = (fixed_dims or {}).get(d.dim_param, 1)
                d.Clear()
                d.dim_value = value
    try:
        m = shape_inference.infer_shapes(m, data_prop=True)
    except Exception:  # noqa: BLE001 - shape inference fails on some custom graphs
        return None
    shapes: dict[str, list[int] | None] = {}
    for vi in (*m.graph.input, *m.graph.value_info, *m.graph.output):
        shapes[vi.name] = _dims(vi)
    for init in m.graph.initializer:
        shapes[init.name] = list(init.dims)
    macs = 0
    for node in m.graph.node:
        if node.op_type in ("Conv", "ConvTranspose"):
            w, y = shapes.get(node.input[1]), shapes.get(node.output[0])
            if w is None or y is None:
                return None
            macs += int(np.prod(y, dtype=np.int64)) * int(np.prod(w[1:], dtype=np.int64))
        elif node.op_type in ("MatMul", "Gemm"):
            a, y = shapes.get(node.input[0]), shapes.get(node.output[0])
            if a is None or y is None:
                return None
            k = a[-1] if node.op_type == "MatMul" else (
                a[0] if any(att.name == "transA" and att.i for att in node.attribute) else a[-1])
            macs += int(np.prod(y, dtype=np.int64)) * int(k)
    return 2.0 * macs / 1e9


def load_onnx(path: str | Path):
    """An ONNX file's ``ModelProto`` and its ``metadata_props`` as a dict.

    Raises:
        InputError: the file is missing or is not an ONNX model.
    """
    import onnx

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "model file not found")
    try:
        model = onnx.load(str(path))
    except Exception as err:  # noqa: BLE001 - protobuf raises its own types
        raise InputError(path, f"not an ONNX model ({type(err).__name__})") from None
    return model, {p.key: p.value for p in model.metadata_props}


def inspect_model(path: str | Path) -> ModelInfo:
    """Read an ONNX file's metadata and count its parameters and compute."""
    path = Path(path)
    model, meta = load_onnx(path)
    kind = meta.get("spdpose.kind", "unknown")
    opset = next((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), 0)
    n_params = sum(int(np.prod(t.dims, dtype=np.int64)) for t in model.graph.initializer)
    if kind == "deformnet":
        categories = json.loads(meta.get("spdpose.categories", "[]"))
        sizes = {k: int(meta[f"spdpose.{k}"]) for k in ("crop_size", "n_pts", "nv_prior")
                 if f"spdpose.{k}" in meta}
    elif kind == "segmenter":
        categories = sorted(set(json.loads(meta.get("spdpose.label_map", "{}")).values()))
        sizes = {k: int(meta[f"spdpose.{k}"]) for k in ("min_size", "max_size")
                 if f"spdpose.{k}" in meta}
    elif kind == "segmenter-rgbd":
        categories = json.loads(meta.get("spdpose.categories", "[]"))
        sizes = {"stride": int(meta.get("spdpose.stride", "16"))}
    elif kind == "instance-classifier":
        categories = json.loads(meta.get("spdpose.categories", "[]"))
        sizes = {k: int(meta[f"spdpose.{k}"]) for k in ("crop_size", "n_pts")
                 if f"spdpose.{k}" in meta}
    else:
        categories, sizes = [], {}
    shown = {k: (v if len(v) < 200 else f"<{len(v)} characters>") for k, v in meta.items()}
    if kind == "segmenter-rgbd":
        # per frame: a 640x480 frame at the model's input scale
        scale = float(meta.get("spdpose.input_scale", "0.5"))
        gflop = count_flops(model, {"h": round(480 * scale), "w": round(640 * scale)})
    else:
        gflop = count_flops(model) if kind != "segmenter" else None
    try:
        training = json.loads(meta.get("spdpose.training", "{}"))
    except json.JSONDecodeError:
        training = {}
    return ModelInfo(path, kind, meta.get("spdpose.name", path.stem), categories, int(opset),
                     n_params, gflop, sizes, shown,
                     training if isinstance(training, dict) else {})


def set_model_metadata(path: str | Path, entries: dict[str, str]) -> None:
    """Set ``metadata_props`` entries of an ONNX file (others kept; the file replaced
    atomically, so a reader never sees half of it).
    """
    import onnx


    path = Path(path)
    model, _ = load_onnx(path)
    kept = [p for p in model.metadata_props if p.key not in entries]
    del model.metadata_props[:]
    model.metadata_props.extend(kept)
    for key, value in entries.items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=key, value=value))
    write_files_atomically(path.parent, {path.name: model.SerializeToString()})
