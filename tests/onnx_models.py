"""Small ONNX files in the DeformNet contract, built with onnx.helper, and a numpy twin of the
tiny network for independent checks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from spdpose.categories import CATEGORIES
from spdpose.pipeline.deformnet import contract_metadata

ALPHA = 40.0   # sharpness of the assignment
GAMMA = 0.05   # weight of the colour feature


def tiny_priors(nv: int = 64, seed: int = 0) -> np.ndarray:
    """(6, nv, 3) float32 priors: points on boxes of category-specific proportions."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(len(CATEGORIES)):
        e = np.array([0.5 + 0.05 * k, 0.6 - 0.03 * k, 0.45 + 0.02 * k])
        e /= np.linalg.norm(e)
        p = rng.uniform(-0.5, 0.5, size=(nv, 3)) * e
        out.append(p)
    return np.stack(out).astype(np.float32)


def tiny_deltas(nv: int = 64, seed: int = 1) -> np.ndarray:
    """(6, nv, 3) float32 constant deformations per category."""
    return (np.random.default_rng(seed).normal(0, 0.01, size=(len(CATEGORIES), nv, 3))
            ).astype(np.float32)


def build_tiny_deformnet(path: Path, *, nv: int = 64, n_pts: int = 128, crop: int = 32,
                         kind: str = "deformnet", metadata: dict | None = None,
                         opset: int = 18) -> Path:
    """Write a tiny DeformNet-contract model.

    assign_mat[b, i, j] = -ALPHA * |c_i - prior_j|^2 + GAMMA * mean_c(img)[b, choose[b, i]],
    with c = points - mean(points) scaled by 2; deltas[b] = D[cat_id[b]].
    """
    priors = tiny_priors(nv)
    deltas = tiny_deltas(nv)
    f32 = TensorProto.FLOAT
    inputs = [
        helper.make_tensor_value_info("points", f32, ["B", n_pts, 3]),
        helper.make_tensor_value_info("img", f32, ["B", 3, crop, crop]),
        helper.make_tensor_value_info("choose", TensorProto.INT64, ["B", n_pts]),
        helper.make_tensor_value_info("cat_id", TensorProto.INT64, ["B"]),
        helper.make_tensor_value_info("prior", f32, ["B", nv, 3]),
    ]
    outputs = [
        helper.make_tensor_value_info("assign_mat", f32, ["B", n_pts, nv]),
        helper.make_tensor_value_info("deltas", f32, ["B", nv, 3]),
    ]
    inits = [
        numpy_helper.from_array(deltas, "D"),
        numpy_helper.from_array(np.array([1], np.int64), "axis1"),
        numpy_helper.from_array(np.array([2.0], np.float32), "two"),
        numpy_helper.from_array(np.array([-ALPHA], np.float32), "neg_alpha"),
        numpy_helper.from_array(np.array([GAMMA], np.float32), "gamma"),
        numpy_helper.from_array(np.array([0, -1], np.int64), "flat_shape"),
        numpy_helper.from_array(np.array([2], np.int64), "axis2"),
        numpy_helper.from_array(np.array([-1], np.int64), "axis_last"),
    ]
    nodes = [
        helper.make_node("ReduceMean", ["points", "axis1"], ["pmean"], keepdims=1),
        helper.make_node("Sub", ["points", "pmean"], ["pc0"]),
        helper.make_node("Mul", ["pc0", "two"], ["pc"]),
        # |c - q|^2 = |c|^2 - 2 c.q + |q|^2
        helper.make_node("Transpose", ["prior"], ["priorT"], perm=[0, 2, 1]),
        helper.make_node("MatMul", ["pc", "priorT"], ["cq"]),
        helper.make_node("Mul", ["pc", "pc"], ["pc2"]),
        helper.make_node("ReduceSum", ["pc2", "axis_last"], ["cn"], keepdims=1),
        helper.make_node("Mul", ["prior", "prior"], ["q2"]),
        helper.make_node("ReduceSum", ["q2", "axis_last"], ["qn0"], keepdims=1),
        helper.make_node("Transpose", ["qn0"], ["qn"], perm=[0, 2, 1]),
        helper.make_node("Mul", ["cq", "two"], ["cq2"]),
        helper.make_node("Sub", ["cn", "cq2"], ["d0"]),
        helper.make_node("Add", ["d0", "qn"], ["dist"]),
        helper.make_node("Mul", ["dist", "neg_alpha"], ["geo"]),
        helper.make_node("ReduceMean", ["img", "axis1"], ["gray"], keepdims=0),
        helper.make_node("Reshape", ["gray", "flat_shape"], ["flat"]),
        helper.make_node("GatherElements", ["flat", "choose"], ["feat"], axis=1),
        helper.make_node("Unsqueeze", ["feat", "axis2"], ["feat3"]),
        helper.make_node("Mul", ["feat3", "gamma"], ["colour"]),
        helper.make_node("Add", ["geo", "colour"], ["assign_mat"]),
        helper.make_node("Gather", ["D", "cat_id"], ["deltas"], axis=0),
    ]
    graph = helper.make_graph(nodes, "tiny_deformnet", inputs, outputs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)])
    model.ir_version = 8
    meta = contract_metadata(list(CATEGORIES), priors, crop_size=crop, n_pts=n_pts,
                             name="tiny-test", description="test model")
    meta["spdpose.kind"] = kind
    if metadata is not None:
        meta.update(metadata)
        meta = {k: v for k, v in meta.items() if v is not None}
    for k, v in meta.items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path


def tiny_forward_numpy(points, img, choose, cat_id, nv: int = 64):
    """Independent numpy evaluation of the tiny model: (nocs (B, n, 3), shape (B, nv, 3))."""
    priors = tiny_priors(nv).astype(np.float64)
    deltas = tiny_deltas(nv).astype(np.float64)
    out_nocs, out_shape = [], []
    for b in range(points.shape[0]):
        c = 2.0 * (points[b] - points[b].mean(axis=0))
        q = priors[cat_id[b]]
        dist = ((c[:, None, :] - q[None, :, :]) ** 2).sum(-1)
        feat = img[b].mean(axis=0).reshape(-1)[choose[b]]
        logits = -ALPHA * dist + GAMMA * feat[:, None]
        a = np.exp(logits - logits.max(axis=1, keepdims=True))
        a /= a.sum(axis=1, keepdims=True)
        shape = q + deltas[cat_id[b]]
        out_nocs.append(a @ shape)
        out_shape.append(shape)
    return np.stack(out_nocs), np.stack(out_shape)


def build_colour_segmenter(path: Path, reds: list[int], boxes_xyxy: list[list[float]],
                           labels: list[int], scores: list[float], label_map: dict,
                           height: int, width: int, *, kind: str = "segmenter") -> Path:
    """A segmenter-contract model whose k-th mask is the pixels of colour (reds[k], 200, 90) in
    the input image; boxes, labels and scores are constants."""
    f32 = TensorProto.FLOAT
    n = len(reds)
    inits = [
        numpy_helper.from_array(np.array(reds, np.float32).reshape(n, 1, 1) / 255.0, "reds"),
        numpy_helper.from_array(np.array([0.5 / 255.0], np.float32), "tol"),
        numpy_helper.from_array(np.array([200.0 / 255.0], np.float32), "green"),
        numpy_helper.from_array(np.array(boxes_xyxy, np.float32), "boxes_c"),
        numpy_helper.from_array(np.array(labels, np.int64), "labels_c"),
        numpy_helper.from_array(np.array(scores, np.float32), "scores_c"),
        numpy_helper.from_array(np.array([0], np.int64), "i0"),
        numpy_helper.from_array(np.array([1], np.int64), "i1"),
        numpy_helper.from_array(np.array([2], np.int64), "i2"),
        numpy_helper.from_array(np.array([3], np.int64), "i3"),
        numpy_helper.from_array(np.array([90.0 / 255.0], np.float32), "blue"),
        numpy_helper.from_array(np.array([n, 1, height, width], np.int64), "mshape"),
    ]
    nodes = [
        helper.make_node("Slice", ["image", "i0", "i1", "i0"], ["r"]),
        helper.make_node("Slice", ["image", "i1", "i2", "i0"], ["g"]),
        helper.make_node("Sub", ["r", "reds"], ["dr"]),
        helper.make_node("Abs", ["dr"], ["adr"]),
        helper.make_node("Less", ["adr", "tol"], ["rmatch"]),
        helper.make_node("Sub", ["g", "green"], ["dg"]),
        helper.make_node("Abs", ["dg"], ["adg"]),
        helper.make_node("Less", ["adg", "tol"], ["gmatch"]),
        helper.make_node("Slice", ["image", "i2", "i3", "i0"], ["b"]),
        helper.make_node("Sub", ["b", "blue"], ["db"]),
        helper.make_node("Abs", ["db"], ["adb"]),
        helper.make_node("Less", ["adb", "tol"], ["bmatch"]),
        helper.make_node("And", ["rmatch", "gmatch"], ["rg"]),
        helper.make_node("And", ["rg", "bmatch"], ["both"]),
        helper.make_node("Cast", ["both"], ["mflat"], to=f32),
        helper.make_node("Reshape", ["mflat", "mshape"], ["masks"]),
        helper.make_node("Identity", ["boxes_c"], ["boxes"]),
        helper.make_node("Identity", ["labels_c"], ["labels"]),
        helper.make_node("Identity", ["scores_c"], ["scores"]),
    ]
    graph = helper.make_graph(
        nodes, "colour_segmenter",
        [helper.make_tensor_value_info("image", f32, [3, height, width])],
        [helper.make_tensor_value_info("boxes", f32, [n, 4]),
         helper.make_tensor_value_info("labels", TensorProto.INT64, [n]),
         helper.make_tensor_value_info("scores", f32, [n]),
         helper.make_tensor_value_info("masks", f32, [n, 1, height, width])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 8
    meta = {"spdpose.kind": kind, "spdpose.contract": "1", "spdpose.name": "colour-test",
            "spdpose.format": "maskrcnn", "spdpose.label_map": json.dumps(label_map),
            "spdpose.mask_threshold": "0.5"}
    for k, v in meta.items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
    onnx.checker.check_model(model)
    onnx.save(model, str(path))
    return path
