"""The catalogue of bad inputs (issue 9): each case damages a copy of the box scene or adds a bad
file, and says which file the one-line error must name and what it must say.

``docs/robustness.md`` shows the same catalogue as a table; ``test_catalogue.py`` runs it.
"""

from __future__ import annotations

import json
import os
import pickle
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import onnx

from spdpose.detect.files import rle_encode

from ..onnx_models import build_colour_segmenter, build_tiny_deformnet


@dataclass
class Bad:
    """What a case expects.

    Attributes:
        culprit: the file (or option) the error line names.
        problem: the problem as the error line states it (the whole text or its start).
        args: ``spdpose predict`` arguments replacing the defaults (RGB DEPTH --nocs-map COORD).
        extra: arguments added to them.
        out: the ``-o`` folder when the case is about it (default: a fresh ``out`` folder).
    """

    culprit: Path | str
    problem: str
    args: list | None = None
    extra: list = field(default_factory=list)
    out: Path | None = None


#: name -> (what is wrong, in words for the docs table; make(frame, tmp) -> Bad)
CASES: dict[str, tuple[str, Callable[[dict, Path], Bad]]] = {}


def case(name: str, what: str):
    def register(fn: Callable[[dict, Path], Bad]) -> Callable[[dict, Path], Bad]:
        CASES[name] = (what, fn)
        return fn

    return register


def write_png_stream(path: Path, width: int, height: int) -> Path:
    """A genuine 8-bit grey PNG of zeros, compressed row block by row block (little memory)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(
            ">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    comp = zlib.compressobj(1)
    block = bytes(width + 1) * 500  # filter byte 0 + zero pixels, 500 rows
    with open(path, "wb") as fh:
        fh.write(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 0,
                                                                       0, 0, 0)))
        for start in range(0, height, 500):
            rows = min(500, height - start)
            data = comp.compress(block[: rows * (width + 1)])
            if data:
                fh.write(chunk(b"IDAT", data))
        fh.write(chunk(b"IDAT", comp.flush()) + chunk(b"IEND", b""))
    return path


def _npy(path: Path, arr: np.ndarray) -> Path:
    np.save(path, arr)
    return path


def _labels(tmp: Path, doc) -> Path:
    path = tmp / "labels.json"
    path.write_text(json.dumps(doc))
    return path


def _masks_with(f: dict, labels: Path) -> list:
    return ["--masks", f["mask"], "--labels", labels]


def _pickle(tmp: Path, payload: bytes) -> Path:
    path = tmp / "dets.pkl"
    path.write_bytes(payload)
    return path


def _result_pickle(tmp: Path, **override) -> Path:
    mask = np.zeros((480, 640, 1), bool)
    mask[200:260, 300:380] = True
    doc = {"rois": np.array([[200, 300, 260, 380]], np.int32), "class_ids": np.array([6]),
           "scores": np.array([0.9], np.float32), "masks": mask}
    doc.update(override)
    return _pickle(tmp, pickle.dumps(doc, protocol=4))


# ---- files: missing, empty, truncated, not an image ------------------------------------------


@case("colour missing", "colour image does not exist")
def _(f, tmp):
    f["rgb"].unlink()
    return Bad(f["rgb"], "colour image file not found")


@case("colour empty", "colour image is an empty file")
def _(f, tmp):
    f["rgb"].write_bytes(b"")
    return Bad(f["rgb"], "colour image file is empty")


@case("colour truncated", "colour PNG cut at 5000 bytes")
def _(f, tmp):
    f["rgb"].write_bytes(f["rgb"].read_bytes()[:5000])
    return Bad(f["rgb"], "not a readable colour image (truncated or corrupt PNG: a chunk extends "
               "past the end of the file)")


@case("colour not an image", "colour path holds text")
def _(f, tmp):
    f["rgb"].write_text("this is not an image\n")
    return Bad(f["rgb"], "not a readable colour image (corrupt or unsupported format)")


@case("colour is a folder", "colour path is a folder")
def _(f, tmp):
    folder = tmp / "x_color.png"
    folder.mkdir()
    return Bad(folder, "colour image path is not a file",
               args=[folder, f["depth"], "--masks", f["mask"], "--meta", f["meta"],
                     "--camera", "real275", "--nocs-map", f["coord"]])


@case("depth missing", "depth image does not exist")
def _(f, tmp):
    f["depth"].unlink()
    return Bad(f["depth"], "depth image file not found")


@case("depth truncated", "depth PNG cut in half")
def _(f, tmp):
    data = f["depth"].read_bytes()
    f["depth"].write_bytes(data[: len(data) // 2])
    return Bad(f["depth"], "not a readable depth image (truncated or corrupt PNG")


@case("depth .npy not numpy", "depth .npy holds text")
def _(f, tmp):
    path = tmp / "depth.npy"
    path.write_text("not numpy")
    return Bad(path, "not a .npy array (no NUMPY header)", args=[f["rgb"], path, "--nocs-map",
                                                                 f["coord"]])


@case("depth .npy header broken", "depth .npy with a cut header (numpy raised TokenError)")
def _(f, tmp):
    path = tmp / "depth.npy"
    path.write_bytes(b"\x93NUMPY\x01\x00\x10\x00{'descr': '<f4',\n")
    return Bad(path, "not a readable .npy array (malformed header)",
               args=[f["rgb"], path, "--nocs-map", f["coord"]])


# ---- colour and depth content -------------------------------------------------------------------


@case("size mismatch", "depth 320x240, colour 640x480")
def _(f, tmp):
    cv2.imwrite(str(f["depth"]), np.full((240, 320), 800, np.uint16))
    return Bad(f["depth"], "depth is 320x240 but the colour image 0000_color.png is 640x480")


@case("depth 8-bit", "depth PNG of 8-bit grey")
def _(f, tmp):
    cv2.imwrite(str(f["depth"]), np.full((480, 640), 80, np.uint8))
    return Bad(f["depth"], "8-bit depth; expected uint16 depth (millimetres by default)")


@case("depth is RGB", "the colour image given as depth")
def _(f, tmp):
    return Bad(f["rgb"], "8-bit colour image given as depth (not CAMERA25-encoded depth); "
               "expected a uint16 depth PNG", args=[f["rgb"], f["rgb"], "--nocs-map", f["coord"]])


@case("depth 16-bit RGB", "depth PNG with three 16-bit channels")
def _(f, tmp):
    cv2.imwrite(str(f["depth"]), np.full((480, 640, 3), 800, np.uint16))
    return Bad(f["depth"], "depth must have one channel, got 3 channels of uint16")


@case("depth all zero", "depth PNG of zeros")
def _(f, tmp):
    cv2.imwrite(str(f["depth"]), np.zeros((480, 640), np.uint16))
    return Bad(f["depth"], "depth has no valid pixels (all zero or missing)")


@case("depth all NaN", "depth .npy of NaN")
def _(f, tmp):
    path = _npy(tmp / "depth.npy", np.full((480, 640), np.nan, np.float32))
    return Bad(path, "depth has no valid pixels (all zero or missing)",
               args=[f["rgb"], path, "--nocs-map", f["coord"]])


@case("depth negative", "depth .npy of negative metres")
def _(f, tmp):
    path = _npy(tmp / "depth.npy", np.full((480, 640), -0.8))
    return Bad(path, "depth holds negative values", args=[f["rgb"], path, "--nocs-map", f["coord"]])


@case("depth int32 .npy", "depth .npy of int32")
def _(f, tmp):
    path = _npy(tmp / "depth.npy", np.full((480, 640), 800, np.int32))
    return Bad(path, "depth array must be float (metres) or uint16, got int32",
               args=[f["rgb"], path, "--nocs-map", f["coord"]])


@case("depth 3-D .npy", "depth .npy of shape (480, 640, 2)")
def _(f, tmp):
    path = _npy(tmp / "depth.npy", np.ones((480, 640, 2), np.float32))
    return Bad(path, "depth array must be 2-D (H, W), got shape (480, 640, 2)",
               args=[f["rgb"], path, "--nocs-map", f["coord"]])


@case("depth scale zero", "--depth-scale 0")
def _(f, tmp):
    return Bad("--depth-scale", "must be a positive number, got 0.0", extra=["--depth-scale", "0"])


@case("seed negative", "--seed -1 (was a ValueError traceback)")
def _(f, tmp):
    return Bad("--seed", "must be a non-negative integer, got -1", extra=["--seed", "-1"])


@case("window too small", "--max-window 0 (was: every object too_few_points)")
def _(f, tmp):
    return Bad("--max-window", "must be at least 6 px, got 0", extra=["--max-window", "0"])


@case("refine unknown", "--refine lm")
def _(f, tmp):
    return Bad("--refine", "must be one of none, icp, icp-scale, got 'lm'",
               extra=["--refine", "lm"])


@case("threads negative", "--threads -2 with a model")
def _(f, tmp):
    path = build_tiny_deformnet(tmp / "tiny.onnx")
    return Bad("--threads", "must be 0 (all cores) or more, got -2",
               args=[f["rgb"], f["depth"], "--model", path, "--threads", "-2"])


# ---- masks, meta, labels ------------------------------------------------------------------------


@case("mask size", "mask 100x100 for a 640x480 frame")
def _(f, tmp):
    cv2.imwrite(str(f["mask"]), np.full((100, 100, 3), 255, np.uint8))
    return Bad(f["mask"], "mask is 100x100 but the frame is 640x480")


@case("mask missing", "--masks names no file")
def _(f, tmp):
    missing = tmp / "none_mask.png"
    return Bad(missing, "mask file not found", extra=["--masks", missing, "--meta", f["meta"]])


@case("mask float", "mask stored as 32-bit float TIFF")
def _(f, tmp):
    path = tmp / "mask.tiff"
    cv2.imwrite(str(path), np.ones((480, 640), np.float32))
    return Bad(path, "mask must hold 8- or 16-bit integers, got float32",
               extra=["--masks", path, "--meta", f["meta"]])


@case("id missing from meta", "mask instance 4 not in _meta.txt")
def _(f, tmp):
    f["meta"].write_text("1 5 a\n2 6 b\n3 4 c\n")
    return Bad(f["meta"], "instance 4 of 0000_mask.png has no label")


@case("meta malformed", "_meta.txt line of two fields")
def _(f, tmp):
    f["meta"].write_text("1 5\n")
    return Bad(f["meta"], "line 1: expected 'instance_id class_id [synset] model_id', got 2 fields")


@case("meta class id", "_meta.txt class id 9")
def _(f, tmp):
    f["meta"].write_text("1 9 a\n")
    return Bad(f["meta"], "line 1: class id 9 is not one of 0..6")


@case("meta empty", "_meta.txt without lines")
def _(f, tmp):
    f["meta"].write_text("\n")
    return Bad(f["meta"], "meta file lists no instances")


@case("unknown category", "--labels names 'teapot'")
def _(f, tmp):
    labels = _labels(tmp, {"1": "teapot", "2": "mug", "3": "can", "4": "camera"})
    return Bad(labels, "instance 1: unknown category 'teapot' (known: bottle, bowl, camera, can, "
               "laptop, mug)", extra=_masks_with(f, labels))


@case("labels not JSON", "--labels file of text")
def _(f, tmp):
    labels = tmp / "labels.json"
    labels.write_text("1: mug")
    return Bad(labels, "not valid JSON (Extra data: line 1 column 2 (char 1))",
               extra=_masks_with(f, labels))


@case("labels infinite id", "--labels id Infinity (was OverflowError)")
def _(f, tmp):
    labels = tmp / "labels.json"
    labels.write_text('[{"instance_id": Infinity, "category": "mug"}]')
    return Bad(labels, "instance id inf is not an integer", extra=_masks_with(f, labels))


@case("labels score huge", "--labels score 10**400 (was OverflowError)")
def _(f, tmp):
    labels = tmp / "labels.json"
    labels.write_text('{"1": {"category": "mug", "score": 1%s}}' % ("0" * 400))
    return Bad(labels, "instance 1: score must be a number in [0, 1]", extra=_masks_with(f, labels))


@case("labels nested", "--labels nested 100000 deep (was RecursionError)")
def _(f, tmp):
    labels = tmp / "labels.json"
    labels.write_text("[" * 100_000)
    return Bad(labels, "not valid JSON (nested too deeply)", extra=_masks_with(f, labels))


# ---- detection files ----------------------------------------------------------------------------


def _dets(tmp: Path, items) -> Path:
    path = tmp / "dets.json"
    path.write_text(json.dumps({"detections": items}))
    return path


def _rle(h: int = 480, w: int = 640) -> dict:
    mask = np.zeros((h, w), bool)
    mask[h // 3: h // 2, w // 3: w // 2] = True
    return rle_encode(mask)


@case("detections unknown category", "detections JSON category 'teapot'")
def _(f, tmp):
    path = _dets(tmp, [{"category": "teapot", "mask": _rle()}])
    return Bad(path, "detection 0: unknown category 'teapot'", extra=["--detections", path])


@case("detections mask size", "RLE mask 320x240 for a 640x480 frame")
def _(f, tmp):
    path = _dets(tmp, [{"category": "mug", "mask": _rle(240, 320)}])
    return Bad(path, "detection 0: mask is 320x240, the frame is 640x480",
               extra=["--detections", path])


@case("detections bad id", "detections JSON instance_id 'abc' (was ValueError)")
def _(f, tmp):
    path = _dets(tmp, [{"category": "mug", "mask": _rle(), "instance_id": "abc"}])
    return Bad(path, "detection 0: instance_id must be an integer", extra=["--detections", path])


@case("detections bbox infinite", "detections JSON bbox with Infinity (was OverflowError)")
def _(f, tmp):
    path = tmp / "dets.json"
    path.write_text('[{"category": "mug", "mask": ' + json.dumps(_rle())
                    + ', "bbox": [0, 0, Infinity, 5]}]')
    return Bad(path, "detection 0: bbox must be [x1, y1, x2, y2]", extra=["--detections", path])


@case("detections RLE bomb", "RLE claiming 100000x100000 (checked before decoding)")
def _(f, tmp):
    path = _dets(tmp, [{"category": "mug", "mask": {"size": [100_000, 100_000],
                                                    "counts": [10_000_000_000]}}])
    return Bad(path, "detection 0: mask is 100000x100000, the frame is 640x480",
               extra=["--detections", path])


@case("pickle runs code", "result pickle calling os.system")
def _(f, tmp):
    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {tmp / 'pwned'}",))

    path = _pickle(tmp, pickle.dumps({"rois": Evil()}))
    return Bad(path, f"refusing to unpickle {os.name}.system: only numpy arrays and plain "
               "containers are allowed", extra=["--detections", path])


@case("pickle allocates", "pickle calling bytearray(2**28)")
def _(f, tmp):
    path = _pickle(tmp, b"\x80\x02c__builtin__\nbytearray\nJ\x00\x00\x00\x10\x85R.")
    return Bad(path, "refusing to unpickle bytearray(268435456)", extra=["--detections", path])


@case("pickle memo bomb", "12-byte pickle with memo index 2**25 (was 512 MB)")
def _(f, tmp):
    path = _pickle(tmp, b"\x80\x04]r" + struct.pack("<I", 2**25) + b".")
    return Bad(path, "refusing to unpickle: memo index 33554432 is larger than the file",
               extra=["--detections", path])


@case("pickle score", "result pickle with score 5")
def _(f, tmp):
    path = _result_pickle(tmp, scores=np.array([5.0]))
    return Bad(path, "detection 0: score 5 is not a number in [0, 1]", extra=["--detections", path])


@case("pickle rois", "result pickle with 3 numbers as rois (was ValueError)")
def _(f, tmp):
    path = _result_pickle(tmp, rois=np.zeros(3))
    return Bad(path, "malformed detections: rois, class_ids and scores must be numeric arrays",
               extra=["--detections", path])


# ---- intrinsics ---------------------------------------------------------------------------------


@case("focal zero", "intrinsics.json fx 0")
def _(f, tmp):
    f["intrinsics"].write_text('{"fx": 0, "fy": 500, "cx": 320, "cy": 240}')
    return Bad(f["intrinsics"], "focal length must be positive (fx=0, fy=500)")


@case("focal negative", "--fx -500")
def _(f, tmp):
    return Bad("--fx/--fy/--cx/--cy", "focal length must be positive (fx=-500, fy=500)",
               extra=["--fx", "-500", "--fy", "500", "--cx", "320", "--cy", "240"])


@case("focal absurd", "--fx 1e308 --fy 1e308")
def _(f, tmp):
    return Bad("--fx/--fy/--cx/--cy", "focal length fx=1e+308 px is outside 0.1x..20x the image "
               "width (64..12800 px for 640x480): no real camera has it",
               extra=["--fx", "1e308", "--fy", "1e308", "--cx", "320", "--cy", "240"])


@case("focal too short", "intrinsics.json fy 5 for a 640 px wide image")
def _(f, tmp):
    f["intrinsics"].write_text('{"fx": 500, "fy": 5, "cx": 320, "cy": 240}')
    return Bad(f["intrinsics"], "focal length fy=5 px is outside 0.1x..20x the image width "
               "(64..12800 px for 640x480): no real camera has it")


@case("principal point outside", "intrinsics.json cx 1000 for a 640 px wide image")
def _(f, tmp):
    f["intrinsics"].write_text('{"fx": 500, "fy": 500, "cx": 1000, "cy": 240}')
    return Bad(f["intrinsics"], "principal point (1000, 240) lies outside the 640x480 image")


@case("principal point outside (options)", "--cx -5")
def _(f, tmp):
    return Bad("--fx/--fy/--cx/--cy", "principal point (-5, 240) lies outside the 640x480 image",
               extra=["--fx", "500", "--fy", "500", "--cx", "-5", "--cy", "240"])


@case("intrinsics shape", "intrinsics K of 2x2")
def _(f, tmp):
    f["intrinsics"].write_text('{"K": [[500, 0], [0, 500]]}')
    return Bad(f["intrinsics"], "camera matrix must be 3x3, got shape (2, 2)")


@case("intrinsics ragged", "intrinsics K of rows of 3, 2 and 3 numbers")
def _(f, tmp):
    f["intrinsics"].write_text('{"K": [[500, 0, 320], [0, 500], [0, 0, 1]]}')
    return Bad(f["intrinsics"], "camera matrix holds non-numeric values or is not a 3x3 matrix")


@case("intrinsics non-numeric", "intrinsics.json fx 'abc'")
def _(f, tmp):
    f["intrinsics"].write_text('{"fx": "abc", "fy": 500, "cx": 320, "cy": 240}')
    return Bad(f["intrinsics"], "intrinsics fx must be a number, got 'abc'")


@case("intrinsics huge", "intrinsics.json fx 10**400 (was OverflowError)")
def _(f, tmp):
    f["intrinsics"].write_text('{"fx": 1%s, "fy": 500, "cx": 320, "cy": 240}' % ("0" * 400))
    return Bad(f["intrinsics"], "intrinsics fx is too large")


@case("intrinsics text", "intrinsics text file of 3 numbers")
def _(f, tmp):
    path = tmp / "K.txt"
    path.write_text("500 320 240\n")
    return Bad(path, "camera matrix must be 3x3, got shape (3,)", extra=["--intrinsics", path])


@case("intrinsics other size", "intrinsics for 1280x720 images")
def _(f, tmp):
    f["intrinsics"].write_text('{"fx": 500, "fy": 500, "cx": 320, "cy": 240, "width": 1280, '
                               '"height": 720}')
    return Bad(f["intrinsics"], "intrinsics are for 1280x720 images but the image is 640x480")


@case("no intrinsics", "no intrinsics given or beside the image")
def _(f, tmp):
    f["intrinsics"].unlink()
    return Bad(f["rgb"], "no camera intrinsics: give the camera with --intrinsics FILE")


# ---- model files --------------------------------------------------------------------------------


@case("model not ONNX", "--model of text")
def _(f, tmp):
    path = tmp / "model.onnx"
    path.write_bytes(b"this is not a model")
    return Bad(path, "not a loadable ONNX model (", args=[f["rgb"], f["depth"], "--model", path])


@case("model wrong kind", "a segmenter given as --model")
def _(f, tmp):
    path = build_tiny_deformnet(tmp / "seg.onnx", kind="segmenter")
    return Bad(path, "not a DeformNet model: it is an spdpose 'segmenter' model",
               args=[f["rgb"], f["depth"], "--model", path])


@case("segmenter wrong kind", "a DeformNet given as --segmenter")
def _(f, tmp):
    model = build_tiny_deformnet(tmp / "tiny.onnx")
    path = build_tiny_deformnet(tmp / "deformnet-as-seg.onnx")
    return Bad(path, "not a segmenter: it is an spdpose 'deformnet' model",
               args=[f["rgb"], f["depth"], "--model", model, "--segmenter", path])


@case("model without metadata", "ONNX file without spdpose metadata")
def _(f, tmp):
    path = build_tiny_deformnet(tmp / "plain.onnx")
    model = onnx.load(path)
    del model.metadata_props[:]
    onnx.save(model, path)
    return Bad(path, "not a DeformNet model: it is an ONNX model without spdpose metadata",
               args=[f["rgb"], f["depth"], "--model", path])


@case("model metadata missing", "DeformNet without spdpose.priors")
def _(f, tmp):
    path = build_tiny_deformnet(tmp / "nopriors.onnx", metadata={"spdpose.priors": None})
    return Bad(path, "DeformNet metadata lacks spdpose.priors",
               args=[f["rgb"], f["depth"], "--model", path])


@case("model newer opset", "DeformNet stamped with ONNX opset 30")
def _(f, tmp):
    path = build_tiny_deformnet(tmp / "opset30.onnx", opset=30)
    return Bad(path, "not a loadable ONNX model (it needs ONNX opset 30, newer than onnxruntime",
               args=[f["rgb"], f["depth"], "--model", path])


@case("model newer contract", "DeformNet of contract 9")
def _(f, tmp):
    path = build_tiny_deformnet(tmp / "c9.onnx", metadata={"spdpose.contract": "9"})
    return Bad(path, "DeformNet contract 9 is newer than this spdpose supports (1); upgrade "
               "spdpose", args=[f["rgb"], f["depth"], "--model", path])


def _segmenter_naming(tmp: Path, classifier: str) -> Path:
    """A copy of the bundled RGB-D segmenter whose metadata names ``classifier``."""
    import shutil

    from spdpose.models import default_segmenter
    from spdpose.models.info import set_model_metadata

    path = tmp / "seg.onnx"
    shutil.copy(default_segmenter(), path)
    set_model_metadata(path, {"spdpose.classifier": classifier})
    return path


@case("segmenter classifier missing", "RGB-D segmenter naming a classifier not beside it")
def _(f, tmp):
    model = build_tiny_deformnet(tmp / "tiny.onnx")
    path = _segmenter_naming(tmp, "cls.onnx")
    return Bad(path, "its instance classifier cls.onnx is missing beside it",
               args=[f["rgb"], f["depth"], "--model", model, "--segmenter", path])


@case("segmenter classifier elsewhere", "RGB-D segmenter naming '../cls.onnx'")
def _(f, tmp):
    model = build_tiny_deformnet(tmp / "tiny.onnx")
    path = _segmenter_naming(tmp, "../cls.onnx")
    return Bad(path, "spdpose.classifier must be a file name beside it, not '../cls.onnx'",
               args=[f["rgb"], f["depth"], "--model", model, "--segmenter", path])


@case("segmenter unknown category", "segmenter label map naming 'teapot'")
def _(f, tmp):
    model = build_tiny_deformnet(tmp / "tiny.onnx")
    path = tmp / "seg.onnx"
    build_colour_segmenter(path, [40], [[0, 0, 10, 10]], [1], [0.9], {"1": "teapot"}, 480, 640)
    return Bad(path, "segmenter maps to unknown categories ['teapot']",
               args=[f["rgb"], f["depth"], "--model", model, "--segmenter", path])


# ---- outputs and resource bounds ----------------------------------------------------------------


@case("output is a file", "-o names an existing file")
def _(f, tmp):
    out = tmp / "out"
    out.write_text("x")
    return Bad(out, "output path exists and is not a folder", out=out)


@case("output under a file", "-o names a folder inside a file")
def _(f, tmp):
    (tmp / "plain").write_text("x")
    out = tmp / "plain" / "out"
    return Bad(out, "cannot create the output folder (Not a directory)", out=out)


@case("image 12000x9000", "a genuine 12000x9000 PNG as colour (refused from its header)")
def _(f, tmp):
    path = write_png_stream(tmp / "huge_color.png", 12000, 9000)
    return Bad(path, "12000x9000 image is larger than 64000000 pixels",
               args=[path, f["depth"], "--camera", "real275", "--masks", f["mask"],
                     "--meta", f["meta"], "--nocs-map", f["coord"]])


@case("depth 2 GB", "a 2 GiB depth PNG (sparse file; refused unread)")
def _(f, tmp):
    path = tmp / "huge_depth.png"
    with open(path, "wb") as fh:
        fh.write(f["depth"].read_bytes()[:64])
        fh.truncate(2 << 30)
    return Bad(path, "depth image file of 2147483648 bytes is larger than the 1073741824 bytes "
               "allowed", args=[f["rgb"], path, "--nocs-map", f["coord"]])


@case("depth 2 GB .npy", "a 2 GiB uint16 .npy of 40000x25000 (memory-mapped, refused unread)")
def _(f, tmp):
    path = tmp / "huge_depth.npy"
    np.lib.format.open_memmap(path, mode="w+", dtype=np.uint16, shape=(40000, 25000)).flush()
    return Bad(path, "depth array of (40000, 25000) is larger than 64000000 pixels",
               args=[f["rgb"], path, "--nocs-map", f["coord"]])
