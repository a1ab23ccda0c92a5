"""int8 DeformNet files: onnxruntime static quantisation calibrated on synthetic frames.

The float32 model's inputs are taken from synthetic frames (``spdpose.synth``, a seed other
than the one ``spdpose bench`` measures with) exactly as ``predict`` prepares them; the
activation ranges seen there fix the int8 scales (QDQ format: uint8 activations, int8 weights
per output channel, the combination onnxruntime's x86 kernels run fastest). The result is an
ordinary spdpose DeformNet file with the float model's metadata, marked ``spdpose.quantized``.
Whether its answers are close enough is measured, not assumed: ``spdpose bench --model
FLOAT.onnx --model INT8.onnx`` reports the speed-up and the rotation, translation and size
differences on the same frames (BENCHMARKS.md).
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnxruntime as ort
from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
from onnxruntime.quantization.shape_inference import quant_pre_process

from spdpose.detect.detection import detections_from_files
from spdpose.errors import InputError
from spdpose.io.intrinsics import load_intrinsics
from spdpose.io.outputs import umask_mode
from spdpose.models.info import load_onnx
from spdpose.pipeline.deformnet import INPUT_NAMES, KIND, OUTPUT_NAMES, DeformNetSession
from spdpose.pipeline.jobs import frame_files
from spdpose.pipeline.predictor import load_frame
from spdpose.pipeline.preprocess import prepare_instance
from spdpose.synth.generate import synth_frames

#: Default calibration: frames and seed of the synthetic scenes.
CALIBRATION_FRAMES = 16
CALIBRATION_SEED = 1000
METHODS = ("minmax", "percentile", "entropy")
#: Which multiply-add nodes each ``--int8-scope`` quantises (prefixes of the exported node
#: names; None: all of them). Measured (BENCHMARKS.md, "int8"): on the bundled light network
#: int8 in the ResNet backbone moves the answers by 0.6 degrees and 0.5 mm (median), ``psp`` by
#: 4 degrees and ``all`` by 10, and none of them is faster; on the official-size network
#: (random weights, so speed only) ``backbone`` is 1.2-1.4x, ``psp`` 1.9-2.1x and ``all``
#: 2.3-2.5x faster than float32.
SCOPES: dict[str, tuple[str, ...] | None] = {
    "backbone": ("/psp/feats/",),
    "backbone+up1": ("/psp/feats/", "/psp/up_1/"),
    "psp": ("/psp/",),
    "all": None,
}
DEFAULT_SCOPE = "backbone"


@dataclass(frozen=True)
class QuantizeReport:
    """What a quantisation produced.

    Attributes:
        path: the int8 file.
        calibration_frames: synthetic frames whose instances calibrated the ranges.
        calibration_instances: instances in them.
        max_abs_diff_assign, max_abs_diff_deltas: largest |float32 - int8| of the raw outputs
            on the calibration inputs (informative; the answers are what bench compares).
        size_bytes: file size of the int8 model.
    """

    path: Path
    calibration_frames: int
    calibration_instances: int
    max_abs_diff_assign: float
    max_abs_diff_deltas: float
    size_bytes: int


def calibration_feeds(model: str | Path, frames: int = CALIBRATION_FRAMES,
                      seed: int = CALIBRATION_SEED, folder: Path | None = None) -> list[dict]:
    """The network inputs of every instance of synthetic frames, prepared as ``predict``
    prepares them, one feed (batch of 1) per instance: histogram calibrators need equal shapes.

    Args:
        model: the float32 DeformNet file (its sizes, categories and priors are used).
        frames: synthetic frames to make.
        seed: their seed.
        folder: where to write them (default: a temporary folder, removed afterwards).
    """
    session = DeformNetSession(model, threads=1)
    with tempfile.TemporaryDirectory(prefix="spdpose-calib-") as tmp:
        where = Path(folder) if folder is not None else Path(tmp)
        synth_frames(where, frames, seed)
        intr = load_intrinsics(where / "intrinsics.json")
        rng = np.random.default_rng(seed)
        feeds = []
        for f in frame_files(where):
            frame = load_frame(f.rgb, f.depth, intr)
            dets = detections_from_files(f.masks, (frame.height, frame.width), meta_path=f.meta)
            insts, cats = [], []
            for det in dets:
                cat = session.category_index(det.category)
                if cat is None:
                    continue
                inst, _ = prepare_instance(frame.rgb, frame.depth.metres, det.mask, det.bbox,
                                           frame.intrinsics, rng, n_pts=session.n_pts,
                                           crop_size=session.crop_size)
                if inst is not None:
                    insts.append(inst)
                    cats.append(cat)
            for inst, cat in zip(insts, cats, strict=True):
                cat_id = np.array([cat], np.int64)
                feeds.append({
                    "points": inst.points[None].astype(np.float32),
                    "img": inst.rgb[None].astype(np.float32),
                    "choose": inst.choose[None].astype(np.int64),
                    "cat_id": cat_id,
                    "prior": session.priors[cat_id],
                })
    if not feeds:
        raise InputError(model, "no calibration instance could be prepared")
    return feeds


class _Reader:
    """onnxruntime CalibrationDataReader over prepared feeds."""

    def __init__(self, feeds: list[dict], names: set[str]):
        self._feeds = [{k: v for k, v in f.items() if k in names} for f in feeds]
        self._it = iter(self._feeds)

    def get_next(self):
        return next(self._it, None)

    def rewind(self):
        self._it = iter(self._feeds)


def quantize_deformnet(model: str | Path, out: str | Path, *, frames: int = CALIBRATION_FRAMES,
                       seed: int = CALIBRATION_SEED, method: str = "minmax",
                       scope: str = DEFAULT_SCOPE,
                       op_types: tuple[str, ...] = ("Conv", "MatMul", "Gemm"),
                       exclude: tuple[str, ...] = ()) -> QuantizeReport:
    """Static int8 quantisation of a float32 DeformNet file, written atomically to ``out``.

    Args:
        model: the float32 DeformNet ONNX file.
        out: the int8 file to write.
        frames, seed: the synthetic calibration frames.
        method: calibration of the activation ranges: ``minmax``, ``percentile`` (99.999 %)
            or ``entropy``.
        scope: which part of the network becomes int8 (:data:`SCOPES`).
        op_types: operator types to quantise (the multiply-add heavy ones by default).
        exclude: further node names to keep in float32.
    """
    import onnx


    model, out = Path(model), Path(out)
    if method not in METHODS:
        raise InputError("--calibration", f"must be one of {', '.join(METHODS)}, got {method!r}")
    float_model, meta = load_onnx(model)
    if meta.get("spdpose.kind") != KIND:
        raise InputError(model, "not a DeformNet model (only DeformNet files are quantised)")
    if meta.get("spdpose.quantized"):
        raise InputError(model, f"already quantised ({meta['spdpose.quantized']})")
    if scope not in SCOPES:
        raise InputError("--int8-scope", f"must be one of {', '.join(SCOPES)}, got {scope!r}")
    prefixes = SCOPES[scope]
    candidates = [n.name for n in float_model.graph.node if n.op_type in op_types]
    chosen = [n for n in candidates
              if (prefixes is None or n.startswith(prefixes)) and n not in exclude]
    if not chosen:
        raise InputError(model, f"no {'/'.join(op_types)} node in int8 scope {scope!r} "
                         "(scopes other than 'all' need spdpose's DeformNet export)")
    feeds = calibration_feeds(model, frames, seed)
    calib = {"minmax": CalibrationMethod.MinMax, "percentile": CalibrationMethod.Percentile,
             "entropy": CalibrationMethod.Entropy}[method]
    with tempfile.TemporaryDirectory(prefix="spdpose-quant-") as tmp:
        pre = Path(tmp) / "pre.onnx"
        try:
            quant_pre_process(str(model), str(pre), skip_symbolic_shape=True)
        except Exception:  # noqa: BLE001 - optional optimisation; quantise the file as it is
            pre = model
        if pre != model:  # the optimisation must keep the chosen nodes' names
            names = {n.name for n in onnx.load(str(pre)).graph.node}
            if not set(chosen) <= names:
                pre = model
        q_path = Path(tmp) / "int8.onnx"
        extra = {"ActivationSymmetric": False, "WeightSymmetric": True}
        if method == "percentile":
            extra["CalibPercentile"] = 99.999
        quantize_static(str(pre), str(q_path), _Reader(feeds, set(INPUT_NAMES)),
                        quant_format=QuantFormat.QDQ, op_types_to_quantize=list(op_types),
                        per_channel=True, reduce_range=False,
                        activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8,
                        nodes_to_quantize=chosen, calibrate_method=calib,
                        extra_options=extra)
        qm = onnx.load(str(q_path))
        meta["spdpose.name"] = meta.get("spdpose.name", model.stem) + "-int8"
        meta["spdpose.quantized"] = json.dumps({
            "format": "int8 static QDQ (uint8 activations, int8 per-channel weights)",
            "calibration": method, "frames": frames, "seed": seed, "scope": scope,
            "nodes": len(chosen), "from": model.name})
        del qm.metadata_props[:]
        for k, v in meta.items():
            qm.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
        onnx.save(qm, str(q_path))
        # Informative: raw output differences on the calibration inputs.
        opts = ort.SessionOptions()
        opts.log_severity_level = 3
        s_f = ort.InferenceSession(str(model), opts, providers=["CPUExecutionProvider"])
        s_q = ort.InferenceSession(str(q_path), opts, providers=["CPUExecutionProvider"])
        da = dd = 0.0
        for feed in feeds[:8]:
            ref = s_f.run(list(OUTPUT_NAMES), feed)
            got = s_q.run(list(OUTPUT_NAMES), feed)
            da = max(da, float(np.abs(ref[0] - got[0]).max()))
            dd = max(dd, float(np.abs(ref[1] - got[1]).max()))
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_out = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent)
        os.close(fd)
        try:
            os.replace(q_path, tmp_out)
            os.chmod(tmp_out, umask_mode())
            os.replace(tmp_out, out)
        finally:
            Path(tmp_out).unlink(missing_ok=True)
    return QuantizeReport(out, frames, len(feeds), da, dd, out.stat().st_size)
