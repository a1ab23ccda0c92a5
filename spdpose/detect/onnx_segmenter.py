"""Image-only ONNX instance segmenters (the segmenter contract, docs/models.md; what a
torchvision Mask R-CNN gives after ``spdpose export maskrcnn``), the protocol every segmenter
follows, and a segmenter file's default score threshold.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.detect.detection import Detection, box_from_xyxy, keep_best
from spdpose.errors import InputError
from spdpose.geometry.camera import Intrinsics
from spdpose.runtime.onnx_session import OpenedModel, open_model

SEGMENTER_KIND = "segmenter"
SEGMENTER_CONTRACT = 1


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
                                  box_from_xyxy(boxes[k], h, w)))
        return keep_best(dets, score_threshold, max_objects)


