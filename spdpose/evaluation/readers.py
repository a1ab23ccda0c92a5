"""Reading predictions and ground truth into per-frame instance arrays.

Predictions: spdpose frame JSON documents (a folder of ``<frame>.json``, searched recursively, or
one JSON Lines file). Ground truth: a folder of ``spdpose synth`` labels (``NNNN_label.json``) or a
NOCS dataset folder (``NNNN_label.pkl`` as the SPD data preparation writes them, or the NOCS
``gts`` pickles). Alternatively one folder of reference result pickles (``results_*.pkl``) holds
both sides.

Frames are matched by name: a file's path relative to its folder without the suffix
(``scene_1/0002.json`` <-> ``scene_1/0002_label.pkl``; in flat folders simply the stem). A JSON
Lines document is named by its ``frame`` field.

What the metric needs per instance is the reference's: the NOCS -> camera ``sRT`` (scale in its
rotation block, translation in metres) and the box size in NOCS units (a prediction's
``nocs_size``, a label's ``nocs_extent``, the pickles' ``size``/``*_scales``).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.errors import InputError
from spdpose.io.json_input import parse_json, read_json
from spdpose.io.safe_pickle import load_pickle

FRAME_SCHEMA = "spdpose.frame/1"
_RESULT_KEYS = ("gt_class_ids", "gt_RTs", "gt_scales", "pred_class_ids", "pred_scores",
                "pred_RTs", "pred_scales")
_GTS_NAME = re.compile(r"(scene_\d+|\d{5})_(\d{4})$")


@dataclass(frozen=True)
class Instances:
    """The objects of one frame on one side (predictions or ground truth).

    Attributes:
        class_ids: (N,) int64 NOCS class ids, 1..6.
        srt: (N, 4, 4) float64 NOCS -> camera similarity (scale * R, translation in m).
        sizes: (N, 3) float64 box size in NOCS units.
        scores: (N,) float64 confidences (ground truth: ones).
        handle_visibility: (N,) int64, 0 for a mug whose handle is hidden (predictions: ones).
    """

    class_ids: np.ndarray
    srt: np.ndarray
    sizes: np.ndarray
    scores: np.ndarray
    handle_visibility: np.ndarray

    def __post_init__(self) -> None:
        n = self.class_ids.shape[0]
        shapes = {"class_ids": (n,), "srt": (n, 4, 4), "sizes": (n, 3), "scores": (n,),
                  "handle_visibility": (n,)}
        for name, shape in shapes.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name} has shape {getattr(self, name).shape}, expected {shape}")

    def __len__(self) -> int:
        return int(self.class_ids.shape[0])


@dataclass(frozen=True)
class Frame:
    """Predictions and ground truth of one frame.

    Attributes:
        name: the frame's name (relative path without suffix).
        gt: the ground-truth instances.
        pred: the predicted instances.
    """

    name: str
    gt: Instances
    pred: Instances


@dataclass
class EvaluationInput:
    """The frames to score and what was left out.

    Attributes:
        frames: frames present on both sides, sorted by name.
        only_predictions: frames with predictions but no ground truth (not scored).
        only_ground_truth: frames with ground truth but no predictions (not scored).
        source: a short description of the inputs, for the report.
    """

    frames: list[Frame]
    only_predictions: list[str] = field(default_factory=list)
    only_ground_truth: list[str] = field(default_factory=list)
    source: str = ""


# --------------------------------------------------------------------------------------------
# Array helpers
# --------------------------------------------------------------------------------------------

def make_instances(source: str | Path, class_ids: object, srt: object, sizes: object,
                   scores: object = None, handle_visibility: object = None) -> Instances:
    """Validate and convert raw per-instance values into :class:`Instances`.

    Raises:
        InputError: wrong shapes, non-finite numbers or class ids outside 1..6.
    """
    try:
        ids = np.asarray(class_ids if class_ids is not None else [], dtype=np.float64).reshape(-1)
        n = ids.shape[0]
        mats = np.asarray(srt, dtype=np.float64).reshape(n, 4, 4)
        size = np.asarray(sizes, dtype=np.float64).reshape(n, 3)
        sc = (np.ones(n) if scores is None
              else np.asarray(scores, dtype=np.float64).reshape(n))
        hv = (np.ones(n) if handle_visibility is None
              else np.asarray(handle_visibility, dtype=np.float64).reshape(n))
    except (TypeError, ValueError) as err:
        raise InputError(source, f"instance arrays of inconsistent shapes or types ({err})") from None
    for name, arr in (("class ids", ids), ("poses", mats), ("sizes", size), ("scores", sc),
                      ("handle visibility", hv)):
        if not np.all(np.isfinite(arr)):
            raise InputError(source, f"non-finite {name}")
    bad = ids[(ids != np.round(ids)) | (ids < 1) | (ids > len(CATEGORIES))]
    if bad.size:
        raise InputError(source, f"class id {bad[0]:g} is not one of 1..{len(CATEGORIES)} "
                         f"({', '.join(CATEGORIES)})")
    return Instances(ids.astype(np.int64), mats, size, sc, hv.astype(np.int64))


# --------------------------------------------------------------------------------------------
# Predictions: spdpose frame documents
# --------------------------------------------------------------------------------------------

def _number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _matrix(value: object, rows: int, cols: int | None) -> bool:
    if not isinstance(value, list) or len(value) != rows:
        return False
    if cols is None:
        return all(_number(v) for v in value)
    return all(isinstance(r, list) and len(r) == cols and all(_number(v) for v in r) for r in value)


def document_instances(doc: object, source: str) -> Instances:
    """The predicted instances of one spdpose frame document.

    Every object counts, whatever its ``status`` (a failed fit is an identity-pose prediction,
    as in the reference). The box is ``sRT`` with ``nocs_size``.

    Raises:
        InputError: the value is not an spdpose frame document, or an object is malformed.
    """
    if not isinstance(doc, dict) or doc.get("schema") != FRAME_SCHEMA:
        raise InputError(source, f"not an spdpose frame document (expected \"schema\": "
                         f"\"{FRAME_SCHEMA}\")")
    objects = doc.get("objects")
    if not isinstance(objects, list):
        raise InputError(source, "frame document without an 'objects' list")
    ids, mats, sizes, scores = [], [], [], []
    for i, obj in enumerate(objects):
        where = f"objects[{i}]"
        if not isinstance(obj, dict):
            raise InputError(source, f"{where} is not an object")
        category = obj.get("category")
        if category not in CATEGORIES:
            raise InputError(source, f"{where}: category {category!r} is not one of "
                             f"{', '.join(CATEGORIES)}")
        cid = obj.get("class_id", CATEGORIES.index(category) + 1)
        if cid != CATEGORIES.index(category) + 1:
            raise InputError(source, f"{where}: class_id {cid!r} does not match category "
                             f"{category!r}")
        if not _number(obj.get("score")):
            raise InputError(source, f"{where}: 'score' must be a number")
        if not _matrix(obj.get("sRT"), 4, 4):
            raise InputError(source, f"{where}: 'sRT' must be a 4x4 matrix of numbers")
        if not _matrix(obj.get("nocs_size"), 3, None):
            raise InputError(source, f"{where}: 'nocs_size' must be 3 numbers")
        ids.append(cid)
        mats.append(obj["sRT"])
        sizes.append(obj["nocs_size"])
        scores.append(obj["score"])
    n = len(ids)
    return make_instances(source, ids, np.reshape(np.asarray(mats, np.float64), (n, 4, 4)),
                          np.reshape(np.asarray(sizes, np.float64), (n, 3)), scores)


def _frame_name(path: Path, root: Path, suffix: str) -> str:
    rel = path.relative_to(root).as_posix()
    return rel[: -len(suffix)] if suffix else rel


def _files(root: Path, pattern: str) -> list[Path]:
    return sorted(p for p in root.rglob(pattern) if p.is_file())


def read_predictions(path: str | Path) -> dict[str, Instances]:
    """Read spdpose predictions: a folder of frame documents or one JSON Lines file.

    Returns:
        frame name -> predicted instances.

    Raises:
        InputError: missing or empty input, a file that is not a frame document, duplicate frames.
    """
    path = Path(path)
    frames: dict[str, Instances] = {}
    if path.is_dir():
        files = _files(path, "*.json")
        if not files:
            raise InputError(path, "no prediction documents (*.json) in this folder")
        for f in files:
            frames[_frame_name(f, path, ".json")] = document_instances(read_json(f), str(f))
        return frames
    if not path.is_file():
        raise InputError(path, "predictions not found (give a folder of frame documents or a "
                         "JSON Lines file)")
    if path.suffix == ".json":
        return {path.stem: document_instances(read_json(path), str(path))}
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(path, f"cannot read ({err})") from None
    for lineno, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        where = f"{path}:{lineno}"
        doc = parse_json(line, where)
        inst = document_instances(doc, where)
        name = doc.get("frame")
        if not isinstance(name, str) or not name:
            raise InputError(where, "document without a 'frame' name")
        if name in frames:
            raise InputError(where, f"frame {name!r} appears twice")
        frames[name] = inst
    if not frames:
        raise InputError(path, "no prediction documents in this file")
    return frames


# --------------------------------------------------------------------------------------------
# Ground truth
# --------------------------------------------------------------------------------------------

def synth_label_instances(doc: object, source: str) -> Instances:
    """The ground-truth instances of one ``spdpose synth`` label document.

    The instances are listed under ``instances`` (or ``objects``); each gives ``class_id`` or
    ``category``, ``sRT`` (or ``scale``, ``rotation``, ``translation``), ``nocs_extent`` and
    optionally ``nocs_center`` (the tight box's centre; the box used is then the origin-centred
    one around it, ``nocs_extent + 2 |nocs_center|``, as a prediction's ``2 max|M|``) and
    ``handle_visibility`` (default 1).
    """
    if not isinstance(doc, dict):
        raise InputError(source, "not a label document (expected a JSON object)")
    items = doc.get("instances", doc.get("objects"))
    if not isinstance(items, list):
        raise InputError(source, "label document without an 'instances' list")
    ids, mats, sizes, hv = [], [], [], []
    for i, obj in enumerate(items):
        where = f"instances[{i}]"
        if not isinstance(obj, dict):
            raise InputError(source, f"{where} is not an object")
        if "class_id" in obj:
            cid = obj["class_id"]
        elif obj.get("category") in CATEGORIES:
            cid = CATEGORIES.index(obj["category"]) + 1
        else:
            raise InputError(source, f"{where}: category {obj.get('category')!r} is not one of "
                             f"{', '.join(CATEGORIES)}")
        if "sRT" in obj:
            if not _matrix(obj["sRT"], 4, 4):
                raise InputError(source, f"{where}: 'sRT' must be a 4x4 matrix of numbers")
            m = np.asarray(obj["sRT"], np.float64)
        else:
            if not (_number(obj.get("scale")) and _matrix(obj.get("rotation"), 3, 3)
                    and _matrix(obj.get("translation"), 3, None)):
                raise InputError(source, f"{where}: needs 'sRT' or 'scale', 'rotation', "
                                 "'translation'")
            m = np.eye(4)
            m[:3, :3] = obj["scale"] * np.asarray(obj["rotation"], np.float64)
            m[:3, 3] = obj["translation"]
        extent = obj.get("nocs_extent", obj.get("nocs_size"))
        if not _matrix(extent, 3, None):
            raise InputError(source, f"{where}: 'nocs_extent' must be 3 numbers")
        centre = obj.get("nocs_center")
        if centre is not None:
            if not _matrix(centre, 3, None):
                raise InputError(source, f"{where}: 'nocs_center' must be 3 numbers")
            # The metric's boxes are centred on the NOCS origin (a prediction's nocs_size is
            # 2 max|M|): the origin-centred box around an off-centre tight box (mugs).
            extent = (np.asarray(extent, np.float64) + 2 * np.abs(centre)).tolist()
        ids.append(cid)
        mats.append(m)
        sizes.append(extent)
        hv.append(obj.get("handle_visibility", 1))
    n = len(ids)
    return make_instances(source, ids, np.reshape(np.asarray(mats), (n, 4, 4)),
                          np.reshape(np.asarray(sizes, np.float64), (n, 3)), None, hv)


def _as_dict(obj: object, source: str) -> dict:
    if not isinstance(obj, dict):
        raise InputError(source, f"expected a dictionary, found {type(obj).__name__}")
    return obj


def nocs_label_instances(gts: object, source: str) -> Instances:
    """The ground truth of an SPD-prepared NOCS ``_label.pkl``.

    Uses ``class_ids``, ``poses`` (else built from ``scales``, ``rotations``, ``translations``),
    ``size`` (NOCS units) and ``handle_visibility`` (default 1), as the SPD evaluation does.
    """
    gts = _as_dict(gts, source)
    if "class_ids" not in gts:
        raise InputError(source, "label pickle without 'class_ids'")
    if "size" not in gts:
        raise InputError(source, "label pickle without 'size' (NOCS model sizes; training "
                         "labels lack them, the test labels of the SPD preparation have them)")
    ids = np.asarray(gts["class_ids"]).reshape(-1)
    n = ids.shape[0]
    if "poses" in gts:
        mats = gts["poses"]
    else:
        try:
            s = np.asarray(gts["scales"], np.float64).reshape(n)
            r = np.asarray(gts["rotations"], np.float64).reshape(n, 3, 3)
            t = np.asarray(gts["translations"], np.float64).reshape(n, 3)
        except (KeyError, ValueError, TypeError):
            raise InputError(source, "label pickle without 'poses' nor 'scales', 'rotations', "
                             "'translations' of matching lengths") from None
        mats = np.tile(np.eye(4), (n, 1, 1))
        mats[:, :3, :3] = s[:, None, None] * r
        mats[:, :3, 3] = t
    return make_instances(source, ids, mats, gts["size"], None, gts.get("handle_visibility"))


def result_instances(result: object, source: str, need_predictions: bool = True
                     ) -> tuple[Instances, Instances | None]:
    """Ground truth and predictions of one reference result dictionary.

    Keys: ``gt_class_ids, gt_RTs, gt_scales, gt_handle_visibility`` (optional, default 1) and,
    when ``need_predictions``, ``pred_class_ids, pred_scores, pred_RTs, pred_scales``.
    """
    result = _as_dict(result, source)
    keys = _RESULT_KEYS if need_predictions else _RESULT_KEYS[:3]
    missing = [k for k in keys if k not in result]
    if missing:
        raise InputError(source, f"result pickle without {', '.join(missing)}")
    gt = make_instances(source, result["gt_class_ids"], result["gt_RTs"], result["gt_scales"],
                        None, result.get("gt_handle_visibility"))
    if not need_predictions:
        return gt, None
    pred = make_instances(source, result["pred_class_ids"], result["pred_RTs"],
                          result["pred_scales"], result["pred_scores"])
    return gt, pred


def _gts_frame_name(path: Path, root: Path) -> str:
    """Name of a NOCS ``gts`` pickle: ``results_real_test_scene_1_0000`` -> ``scene_1/0000``."""
    m = _GTS_NAME.search(path.stem)
    if m is None:
        return _frame_name(path, root, ".pkl")
    return f"{m.group(1)}/{m.group(2)}"


def read_ground_truth(path: str | Path) -> dict[str, Instances]:
    """Read ground truth: synth ``*_label.json``, NOCS ``*_label.pkl`` or NOCS ``gts`` pickles.

    Returns:
        frame name -> ground-truth instances.
    """
    path = Path(path)
    if not path.is_dir():
        raise InputError(path, "ground truth must be a folder (spdpose synth labels or a NOCS "
                         "dataset folder)")
    frames: dict[str, Instances] = {}

    def add(name: str, inst: Instances, source: Path) -> None:
        if name in frames:
            raise InputError(source, f"frame {name!r} has two ground-truth files")
        frames[name] = inst

    for f in _files(path, "*_label.json"):
        add(_frame_name(f, path, "_label.json"), synth_label_instances(read_json(f), str(f)), f)
    for f in _files(path, "*_label.pkl"):
        add(_frame_name(f, path, "_label.pkl"), nocs_label_instances(load_pickle(f), str(f)), f)
    for f in _files(path, "results_*.pkl"):
        gt, _ = result_instances(load_pickle(f), str(f), need_predictions=False)
        add(_gts_frame_name(f, path), gt, f)
    if not frames:
        raise InputError(path, "no ground truth here (*_label.json, *_label.pkl or results_*.pkl)")
    return frames


def read_result_pickles(folder: str | Path) -> list[Frame]:
    """Read a folder of reference result pickles (``results_*.pkl``), in sorted file order.

    A pickle holds one result dictionary or a list of them (as the reference accepts).
    """
    folder = Path(folder)
    files = sorted(p for p in folder.glob("results_*.pkl") if p.is_file())
    if not files:
        raise InputError(folder, "no result pickles (results_*.pkl) in this folder")
    frames: list[Frame] = []
    for f in files:
        data = load_pickle(f)
        items: Iterable[object] = data if isinstance(data, list) else [data]
        for i, item in enumerate(items):
            gt, pred = result_instances(item, str(f))
            name = f.stem if not isinstance(data, list) else f"{f.stem}[{i}]"
            frames.append(Frame(name, gt, pred))
    return frames


def is_result_folder(path: str | Path) -> bool:
    """Whether ``path`` is a folder of reference result pickles (and holds no JSON documents)."""
    path = Path(path)
    return (path.is_dir() and any(p.is_file() for p in path.glob("results_*.pkl"))
            and not any(path.rglob("*.json")))


def load_inputs(predictions: str | Path, ground_truth: str | Path | None) -> EvaluationInput:
    """Read both sides and pair the frames by name.

    Args:
        predictions: a folder of frame documents, a JSON Lines file, or a folder of reference
            result pickles (then ``ground_truth`` must be None).
        ground_truth: the ground-truth folder.

    Raises:
        InputError: unreadable input, or no frame in common.
    """
    predictions = Path(predictions)
    if predictions.is_dir() and not any(predictions.iterdir()):
        raise InputError(predictions, "the folder is empty")
    if is_result_folder(predictions):
        if ground_truth is not None:
            raise InputError(ground_truth, "result pickles carry their own ground truth; give "
                             "the result folder alone")
        frames = read_result_pickles(predictions)
        return EvaluationInput(frames, source=f"reference result pickles in {predictions}")
    if ground_truth is None:
        raise InputError(predictions, "no ground truth: give GT (a synth or NOCS folder), or a "
                         "folder of results_*.pkl alone")
    ground_truth = Path(ground_truth)
    if ground_truth.is_dir() and not any(ground_truth.iterdir()):
        raise InputError(ground_truth, "the folder is empty")
    preds = read_predictions(predictions)
    gts = read_ground_truth(ground_truth)
    common = sorted(set(preds) & set(gts))
    only_p = sorted(set(preds) - set(gts))
    only_g = sorted(set(gts) - set(preds))
    if not common:
        raise InputError(None, f"no frame in common between {predictions} ({len(preds)} frames, "
                         f"e.g. {only_p[0]!r}) and {ground_truth} ({len(gts)} frames, e.g. "
                         f"{only_g[0]!r})")
    frames = [Frame(name, gts[name], preds[name]) for name in common]
    return EvaluationInput(frames, only_p, only_g,
                           source=f"predictions {predictions}, ground truth {ground_truth}")
