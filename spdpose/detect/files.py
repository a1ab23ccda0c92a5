"""Detections from files: the NOCS/SPD Mask R-CNN result pickles (``rois``, ``class_ids``,
``scores``, ``masks``), a JSON detections file, and the RLE masks of the JSON format.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from spdpose.categories import CATEGORIES, category_of
from spdpose.detect.detection import Detection, box_from_xyxy, integer_id, keep_best, unit_score
from spdpose.errors import InputError
from spdpose.io.images import imread
from spdpose.io.json_input import read_json
from spdpose.io.safe_pickle import load_pickle
from spdpose.pipeline.preprocess import mask_bbox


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
        dets.append(Detection(k + 1, category, score, mask, box_from_xyxy((x1, y1, x2, y2), h, w)))
    return dets


def detections_from_json(path: str | Path, image_size: tuple[int, int]) -> list[Detection]:
    """Detections from spdpose's JSON detections file (format in the README)."""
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
                bbox = box_from_xyxy(item["bbox"], h, w)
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
    return keep_best(dets, score_threshold, max_objects)
