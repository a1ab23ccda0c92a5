"""The :class:`Detection` every source gives (category, score, box, mask), the
:class:`Segmenter` protocol every detector kind implements, and detections from files: an
instance mask with a NOCS meta file or a labels JSON.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from spdpose.categories import CATEGORIES, category_of
from spdpose.errors import InputError
from spdpose.geometry.camera import Intrinsics
from spdpose.io.json_input import read_json
from spdpose.io.nocs_files import instance_ids, read_instance_mask, read_meta
from spdpose.pipeline.preprocess import mask_bbox


@dataclass
class Detection:
    """One detected instance.

    Attributes:
        instance_id: id of the instance (its value in the mask file).
        category: one of CATEGORIES.
        score: detector confidence in [0, 1]; 1.0 for given masks without a score.
        mask: (H, W) bool.
        bbox: (y1, x1, y2, x2), px; y2, x2 exclusive.
    """

    instance_id: int
    category: str
    score: float
    mask: np.ndarray
    bbox: tuple[int, int, int, int]


def integer_id(value: object) -> int | None:
    """An instance id from a labels or detections file: an integer (or a JSON number or string
    that is one), else None.
    """
    if isinstance(value, bool):
        return None
    if isinstance(value, float):
        return int(value) if value.is_integer() else None  # NaN and inf are not integers
    if isinstance(value, str) and not re.fullmatch(r"\s*[+-]?[0-9]+\s*", value):
        return None  # int() would also take "1_0" (10) and non-ASCII digits
    try:
        return int(value)  # int, numpy integer, or a string of digits
    except (TypeError, ValueError):
        return None


def unit_score(value: object) -> float | None:
    """A detection score: a finite number in [0, 1] as float, else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return None
    try:
        score = float(value)
    except OverflowError:  # an integer too large for a float
        return None
    return score if math.isfinite(score) and 0.0 <= score <= 1.0 else None


def _labels_from_json(path: Path) -> dict[int, tuple[str, float]]:
    if not path.is_file():
        raise InputError(path, "labels file not found")
    doc = read_json(path)
    items: list[tuple[object, object]]
    if isinstance(doc, dict):
        items = list(doc.items())
    elif isinstance(doc, list):
        items = []
        for entry in doc:
            if not isinstance(entry, dict) or "instance_id" not in entry:
                raise InputError(path, "a labels list must hold objects with an instance_id")
            items.append((entry["instance_id"], entry))
    else:
        raise InputError(path, "labels must be a JSON object or list")
    labels: dict[int, tuple[str, float]] = {}
    for key, value in items:
        inst = integer_id(key)
        if inst is None:
            raise InputError(path, f"instance id {key!r} is not an integer")
        if isinstance(value, str):
            category, score = value, 1.0
        elif isinstance(value, dict) and isinstance(value.get("category"), str):
            category, score = value["category"], value.get("score", 1.0)
        else:
            raise InputError(
                path, f"instance {inst}: expected a category name or {{category, score}}"
            )
        if category not in CATEGORIES:
            raise InputError(
                path, f"instance {inst}: unknown category {category!r} "
                f"(known: {', '.join(CATEGORIES)})"
            )
        checked = unit_score(score)
        if checked is None:
            raise InputError(path, f"instance {inst}: score must be a number in [0, 1]")
        if inst in labels:
            raise InputError(path, f"instance id {inst} appears twice")
        labels[inst] = (category, checked)
    return labels


def _labels_from_meta(path: Path) -> dict[int, tuple[str, float] | None]:
    return {
        e.instance_id: (category_of(e.class_id), 1.0) if e.class_id > 0 else None
        for e in read_meta(path)
    }


def detections_from_files(
    mask_path: str | Path,
    image_size: tuple[int, int],
    *,
    meta_path: str | Path | None = None,
    labels_path: str | Path | None = None,
) -> list[Detection]:
    """Detections from an instance mask and its labels.

    Instances labelled as background (class id 0 in a meta file) are skipped; an instance in
    the mask without a label is an error; labels of instances absent from the mask are ignored
    (fully occluded objects).

    Args:
        mask_path: NOCS instance-id PNG.
        image_size: (height, width) of the frame, px.
        meta_path / labels_path: exactly one of them.
    """
    mask_path = Path(mask_path)
    if (meta_path is None) == (labels_path is None):
        raise InputError(mask_path, "give the instance labels with exactly one of --meta or --labels")
    ids_img = read_instance_mask(mask_path)
    if ids_img.shape != tuple(image_size):
        raise InputError(
            mask_path, f"mask is {ids_img.shape[1]}x{ids_img.shape[0]} but the frame is "
            f"{image_size[1]}x{image_size[0]}"
        )
    label_file = Path(meta_path if meta_path is not None else labels_path)
    labels = (_labels_from_meta(label_file) if meta_path is not None
              else _labels_from_json(label_file))
    detections = []
    for inst in instance_ids(ids_img):
        if inst not in labels:
            raise InputError(label_file, f"instance {inst} of {mask_path.name} has no label")
        label = labels[inst]
        if label is None:
            continue
        mask = ids_img == inst
        bbox = mask_bbox(mask)
        assert bbox is not None  # the id was found in the mask
        detections.append(Detection(inst, label[0], label[1], mask, bbox))
    return detections


def keep_best(dets: list[Detection], score_threshold: float, max_objects: int | None) -> list[Detection]:
    """Keep confident, non-empty detections, best first (stable for equal scores), at most
    ``max_objects``.
    """
    kept = [d for d in dets if d.score >= score_threshold and d.mask.any()]
    kept.sort(key=lambda d: -d.score)
    if max_objects is not None:
        kept = kept[:max_objects]
    return kept


def box_from_xyxy(box, height: int, width: int) -> tuple[int, int, int, int]:
    """(y1, x1, y2, x2) integer box inside the image from float (x1, y1, x2, y2)."""
    x1, y1, x2, y2 = (float(v) for v in box)
    y1i, x1i = max(0, int(math.floor(y1))), max(0, int(math.floor(x1)))
    y2i, x2i = min(height, int(math.ceil(y2))), min(width, int(math.ceil(x2)))
    return y1i, x1i, max(y2i, y1i + 1), max(x2i, x1i + 1)


class Segmenter(Protocol):
    """What the pipeline needs of a detector: every kind provides it (the ONNX segmenters, the
    RGB-D segmenter, the geometric detector).
    """

    needs_depth: bool
    #: threshold used when the caller gives none (from the file's metadata, else
    #: spdpose.detect.onnx_segmenter.DEFAULT_SCORE_THRESHOLD)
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
