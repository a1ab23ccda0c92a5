"""Instance segmenters and detection files: everything that turns a frame into detections.

Sources: an ONNX instance segmenter in the segmenter contract (models/README.md; what a
torchvision Mask R-CNN gives after ``spdpose export maskrcnn``), the NOCS/SPD Mask R-CNN result
pickles (``rois``, ``class_ids``, ``scores``, ``masks``), and a JSON detections file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Protocol

import numpy as np

from spdpose.camera import Intrinsics
from spdpose.categories import CATEGORIES, category_of
from spdpose.detections import Detection, integer_id, unit_score
from spdpose.errors import InputError
from spdpose.json_input import read_json
from spdpose.onnx_session import OpenedModel, open_model
from spdpose.preprocess import mask_bbox

SEGMENTER_KIND = "segmenter"
SEGMENTER_CONTRACT = 1


def _finish(dets: list[Detection], score_threshold: float, max_objects: int | None) -> list[Detection]:
    """Keep confident, non-empty detections, best first (stable for equal scores), at most
    ``max_objects``.
    """
    kept = [d for d in dets if d.score >= score_threshold and d.mask.any()]
    kept.sort(key=lambda d: -d.score)
    if max_objects is not None:
        kept = kept[:max_objects]
    return kept


def _box_from_xyxy(box, height: int, width: int) -> tuple[int, int, int, int]:
    """(y1, x1, y2, x2) integer box inside the image from float (x1, y1, x2, y2)."""
    x1, y1, x2, y2 = (float(v) for v in box)
    y1i, x1i = max(0, int(math.floor(y1))), max(0, int(math.floor(x1)))
    y2i, x2i = min(height, int(math.ceil(y2))), min(width, int(math.ceil(x2)))
    return y1i, x1i, max(y2i, y1i + 1), max(x2i, x1i + 1)


#: Score threshold of detections when neither the user nor the model names one: the
#: reference's Mask R-CNN setting.
DEFAULT_SCORE_THRESHOLD = 0.5
#: Model metadata key of a segmenter's own default score threshold.
SCORE_THRESHOLD_KEY = "spdpose.score_threshold"


def score_threshold_from_metadata(meta: dict[str, str], path: Path) -> float:
    """A segmenter file's default score threshold (``spdpose.score_threshold``, in [0, 1]), or
    :data:`DEFAULT_SCORE_THRESHOLD` when the file names none.
    """
    raw = meta.get(SCORE_THRESHOLD_KEY)
    if raw is None:
        return DEFAULT_SCORE_THRESHOLD
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not 0.0 <= value <= 1.0:
        raise InputError(path, f"malformed segmenter metadata ({SCORE_THRESHOLD_KEY} "
                         f"{raw[:40]!r} is not a number in [0, 1])")
    return value


class OnnxSegmenter:
    """An ONNX instance segmenter in the segmenter contract.

    Args:
        path: the ``.onnx`` file (``spdpose.kind`` = ``segmenter``).
        threads: intra-op threads of onnxruntime (0: all cores).
    """

    def __init__(self, path: str | Path, threads: int = 0, *, opened: OpenedModel | None = None):
        opened = opened or open_model(path, SEGMENTER_KIND, "a segmenter", threads=threads)
        self.path, self._session, self.sha256 = opened.path, opened.session, opened.sha256
        meta = opened.metadata
        try:
            contract = int(meta["spdpose.contract"])
            label_map = json.loads(meta["spdpose.label_map"])
            self.label_map = {int(k): str(v) for k, v in label_map.items()}
            self.mask_threshold = float(meta.get("spdpose.mask_threshold", "0.5"))
        except (KeyError, ValueError, TypeError, AttributeError) as err:
            raise InputError(self.path, f"malformed segmenter metadata ({err!r})") from None
        if contract > SEGMENTER_CONTRACT:
            raise InputError(self.path, f"segmenter contract {contract} is newer than this "
                             f"spdpose supports ({SEGMENTER_CONTRACT}); upgrade spdpose")
        unknown = sorted(set(self.label_map.values()) - set(CATEGORIES))
        if unknown:
            raise InputError(self.path, f"segmenter maps to unknown categories {unknown}")
        self.name = meta.get("spdpose.name", self.path.stem)
        inputs = self._session.get_inputs()
        outputs = {o.name for o in self._session.get_outputs()}
        if len(inputs) != 1 or not {"boxes", "labels", "scores", "masks"} <= outputs:
            raise InputError(self.path, "segmenter must take one image and give boxes, labels, "
                             f"scores and masks (has outputs {sorted(outputs)})")
        self._input = inputs[0].name
        self.needs_depth = False
        self.default_score_threshold = score_threshold_from_metadata(meta, self.path)

    def info(self) -> dict:
        """Model identity for result documents."""
        return {"kind": SEGMENTER_KIND, "name": self.name, "path": str(self.path),
                "sha256": self.sha256, "categories": sorted(set(self.label_map.values()))}

    def detect(self, rgb: np.ndarray, depth_m: np.ndarray | None = None, *,
               score_threshold: float | None = None, max_objects: int | None = None,
               intrinsics: Intrinsics | None = None) -> list[Detection]:
        """Detections of one image (``depth_m`` and ``intrinsics`` are not used: this contract
        sees colour only).

        Args:
            rgb: (H, W, 3) uint8 RGB.
            depth_m: unused (the image-only contract); accepted so that every segmenter is
                called alike.
            score_threshold: minimum score kept; None: the file's own
                (:attr:`default_score_threshold`, as ``spdpose predict`` uses).
            max_objects: keep at most this many, best first.
        """
        if score_threshold is None:
            score_threshold = self.default_score_threshold
        h, w = rgb.shape[:2]
        image = np.ascontiguousarray(rgb.transpose(2, 0, 1), dtype=np.float32) / np.float32(255.0)
        boxes, labels, scores, masks = self._session.run(
            ["boxes", "labels", "scores", "masks"], {self._input: image})
        dets = []
        for k in range(len(scores)):
            category = self.label_map.get(int(labels[k]))
            if category is None:
                continue
            mask = np.asarray(masks[k]).reshape(h, w) >= self.mask_threshold
            dets.append(Detection(k + 1, category, float(scores[k]), mask,
                                  _box_from_xyxy(boxes[k], h, w)))
        return _finish(dets, score_threshold, max_objects)


class Segmenter(Protocol):
    """What the pipeline needs of a segmenter (both contracts provide it)."""

    needs_depth: bool
    #: threshold used when the caller gives none (from the file's metadata, else
    #: DEFAULT_SCORE_THRESHOLD)
    default_score_threshold: float

    def detect(self, rgb: np.ndarray, depth_m: np.ndarray | None = None, *,
               score_threshold: float | None = None, max_objects: int | None = None,
               intrinsics: Intrinsics | None = None) -> list[Detection]:
        """Detections of one frame, best first (``intrinsics``: the camera, for segmenters
        whose second stage measures the instances; ``score_threshold`` None: the file's own,
        :attr:`default_score_threshold`).
        """

    def info(self) -> dict:
        """Model identity for result documents."""


def open_segmenter(path: str | Path, threads: int = 0, *, use_classifier: bool = True
                   ) -> Segmenter:
    """Open a segmenter file of either contract: the image-only instance segmenter
    (:class:`OnnxSegmenter`, e.g. an exported Mask R-CNN) or the light RGB-D one
    (:class:`spdpose.rgbd_segmenter.RgbdSegmenter`, with the instance classifier its metadata
    names unless ``use_classifier`` is False).
    """
    from spdpose import rgbd_segmenter

    opened = open_model(path, (SEGMENTER_KIND, rgbd_segmenter.KIND), "a segmenter",
                        threads=threads)
    if opened.metadata.get("spdpose.kind") == rgbd_segmenter.KIND:
        return rgbd_segmenter.RgbdSegmenter(opened, threads=threads,
                                            use_classifier=use_classifier)
    return OnnxSegmenter(opened.path, opened=opened)


def rle_decode(size: tuple[int, int], counts: list[int]) -> np.ndarray:
    """COCO uncompressed RLE (column-major runs, starting with background) to a (H, W) bool mask.

    Raises:
        ValueError: the counts are not non-negative integers summing to H * W.
    """
    h, w = int(size[0]), int(size[1])
    try:
        counts = np.asarray(counts, dtype=np.int64)
    except OverflowError:
        raise ValueError("RLE counts are too large") from None
    if counts.ndim != 1:
        raise ValueError(f"RLE counts must be a flat list, got shape {counts.shape}")
    if h < 0 or w < 0 or (counts < 0).any() or (counts > h * w).any() or counts.sum() != h * w:
        raise ValueError(f"RLE counts sum to {int(counts.sum())}, expected {h * w}")
    values = np.zeros(len(counts), bool)
    values[1::2] = True
    return np.repeat(values, counts).reshape(w, h).T


def rle_encode(mask: np.ndarray) -> dict:
    """(H, W) bool mask to COCO uncompressed RLE ``{"size": [H, W], "counts": [...]}``."""
    flat = np.asarray(mask, bool).T.reshape(-1)
    change = np.flatnonzero(np.diff(flat.astype(np.int8))) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    counts = np.diff(bounds).tolist()
    if flat.size and flat[0]:
        counts = [0, *counts]
    return {"size": [int(mask.shape[0]), int(mask.shape[1])], "counts": counts}


def detections_from_pickle(path: str | Path, image_size: tuple[int, int]) -> list[Detection]:
    """Detections from a NOCS/SPD Mask R-CNN result pickle (restricted unpickler): ``rois``
    (N, 4) y1 x1 y2 x2, ``class_ids`` 1..6, ``scores``, ``masks`` (H, W, N).
    """
    from spdpose.safe_pickle import load_pickle

    path = Path(path)
    doc = load_pickle(path)
    if not isinstance(doc, dict) or not {"rois", "class_ids", "scores", "masks"} <= set(doc):
        raise InputError(path, "detections pickle needs rois, class_ids, scores and masks")
    try:
        rois = np.asarray(doc["rois"], dtype=np.float64).reshape(-1, 4)
        class_ids = np.asarray(doc["class_ids"], dtype=np.float64).reshape(-1)
        scores = np.asarray(doc["scores"], dtype=np.float64).reshape(-1)
        masks = np.asarray(doc["masks"])
    except (TypeError, ValueError, OverflowError) as err:
        raise InputError(path, f"malformed detections: rois, class_ids and scores must be "
                         f"numeric arrays ({err})") from None
    n = len(class_ids)
    if masks.ndim == 2 and n == 1:
        masks = masks[:, :, None]
    if len(rois) != n or len(scores) != n or (n and masks.shape != (*image_size, n)):
        raise InputError(path, f"inconsistent detections: {len(rois)} rois, {n} class ids, "
                         f"{len(scores)} scores, masks {masks.shape} for a {image_size} frame")
    if not np.isfinite(rois).all():
        raise InputError(path, "malformed detections: rois hold NaN or infinite values")
    h, w = image_size
    dets = []
    for k in range(n):
        if not class_ids[k].is_integer():
            raise InputError(path, f"detection {k}: class id {class_ids[k]:g} is not an integer")
        try:
            category = category_of(int(class_ids[k]))
        except InputError as err:
            raise InputError(path, f"detection {k}: {err.problem}") from None
        score = unit_score(scores[k])
        if score is None:
            raise InputError(path, f"detection {k}: score {scores[k]:g} is not a number in [0, 1]")
        try:
            mask = masks[:, :, k].astype(bool)
        except (TypeError, ValueError) as err:
            raise InputError(path, f"detection {k}: mask is not boolean ({err})") from None
        y1, x1, y2, x2 = rois[k]
        dets.append(Detection(k + 1, category, score, mask, _box_from_xyxy((x1, y1, x2, y2), h, w)))
    return dets


def detections_from_json(path: str | Path, image_size: tuple[int, int]) -> list[Detection]:
    """Detections from spdpose's JSON detections file (format in the README)."""
    from spdpose.images import imread

    path = Path(path)
    doc = read_json(path)
    items = doc.get("detections") if isinstance(doc, dict) else doc
    if not isinstance(items, list):
        raise InputError(path, "expected {\"detections\": [...]} or a list of detections")
    h, w = image_size
    dets = []
    for k, item in enumerate(items):
        where = f"detection {k}"
        if not isinstance(item, dict):
            raise InputError(path, f"{where} is not an object")
        category = item.get("category")
        if category not in CATEGORIES:
            raise InputError(path, f"{where}: unknown category {category!r} "
                             f"(known: {', '.join(CATEGORIES)})")
        score = unit_score(item.get("score", 1.0))
        if score is None:
            raise InputError(path, f"{where}: score must be a number in [0, 1]")
        instance_id = integer_id(item.get("instance_id", k + 1))
        if instance_id is None:
            raise InputError(path, f"{where}: instance_id must be an integer")
        if "mask" in item:
            m = item["mask"]
            try:
                size = [int(v) for v in m["size"]]
            except (KeyError, TypeError, ValueError, OverflowError):
                raise InputError(path, f"{where}: bad RLE mask (needs a size [height, width] of "
                                 "integers)") from None
            if size != [h, w]:  # before decoding: the size decides how much memory it takes
                raise InputError(path, f"{where}: mask is {'x'.join(map(str, size[::-1]))}, the "
                                 f"frame is {w}x{h}")
            try:
                mask = rle_decode(size, m["counts"])
            except (KeyError, TypeError, ValueError) as err:
                raise InputError(path, f"{where}: bad RLE mask ({err})") from None
        elif "mask_png" in item:
            img = imread(path.parent / str(item["mask_png"]), what="mask")
            mask = (img if img.ndim == 2 else img[:, :, 0]) > 0
        else:
            raise InputError(path, f"{where}: needs a 'mask' (RLE) or a 'mask_png'")
        if mask.shape != (h, w):
            raise InputError(path, f"{where}: mask is {mask.shape[1]}x{mask.shape[0]}, the frame "
                             f"is {w}x{h}")
        if "bbox" in item:
            try:
                bbox = _box_from_xyxy(item["bbox"], h, w)
            except (TypeError, ValueError, OverflowError):
                raise InputError(path, f"{where}: bbox must be [x1, y1, x2, y2]") from None
        else:
            bbox = mask_bbox(mask) or (0, 0, 1, 1)
        dets.append(Detection(instance_id, category, score, mask, bbox))
    return dets


def load_detections(path: str | Path, image_size: tuple[int, int], *,
                    score_threshold: float = 0.0,
                    max_objects: int | None = None) -> list[Detection]:
    """Detections from a file: ``.pkl`` (NOCS/SPD Mask R-CNN results) or ``.json``."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "detections file not found")
    if path.suffix.lower() in (".pkl", ".pickle"):
        dets = detections_from_pickle(path, image_size)
    else:
        dets = detections_from_json(path, image_size)
    return _finish(dets, score_threshold, max_objects)
