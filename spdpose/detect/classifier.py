"""The light instance classifier: the category of each instance the RGB-D segmenter found,
from the instance's own colour crop, silhouette, relative depth and metric extent.

The RGB-D segmenter votes an instance's category from per-pixel probabilities of a small
whole-frame network; on synthetic scenes it gives about one instance in seven the wrong category
(mugs, cameras and cans confused) and drops as many for a split vote. This second stage looks at
one instance at a time, as the classification head of a two-stage detector such as Mask R-CNN
does, with the inputs DeformNet gets (the reference's square window, resized crop and valid
pixels: :mod:`spdpose.pipeline.preprocess`).

Contract (``spdpose.kind`` = ``instance-classifier``, models/README.md):
    inputs  ``image`` (B, 5, S, S) float32, S = ``spdpose.crop_size``: the ImageNet-normalised
            colour crop, the silhouette (crop pixels of the sampled valid pixels, dilated by
            one pixel) and their depth relative to the instance's median depth in units of
            ``spdpose.depth_unit_m`` (clipped to +-3, 0 off the silhouette);
            ``shape`` (B, 3) float32: the square roots of the eigenvalues of the points'
            covariance, largest first, in decimetres (the instance's metric extent).
    output  ``logits`` (B, n_cat): the categories of ``spdpose.categories``.

The points are ``spdpose.n_pts`` valid pixels of the window, evenly spaced in raster order
(all of them, repeated, when there are fewer).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.detect.detection import Detection
from spdpose.errors import InputError
from spdpose.geometry.camera import Intrinsics
from spdpose.pipeline.preprocess import prepare_instance
from spdpose.runtime.onnx_session import OpenedModel, open_model

KIND = "instance-classifier"
CONTRACT_VERSION = 1
INPUT_NAMES = ("image", "shape")
OUTPUT_NAME = "logits"
REQUIRED_METADATA = ("spdpose.contract", "spdpose.categories", "spdpose.crop_size",
                     "spdpose.n_pts", "spdpose.depth_unit_m")
#: Clip of the relative depth channel, in depth units.
DEPTH_CLIP = 3.0
_DILATE = np.ones((3, 3), np.uint8)


@dataclass(frozen=True)
class ClassifierSpec:
    """How an instance becomes the classifier's input.

    Attributes:
        crop_size: side of the crop, px.
        n_pts: valid pixels per instance.
        depth_unit_m: metres per unit of the relative depth channel.
    """

    crop_size: int = 96
    n_pts: int = 1024
    depth_unit_m: float = 0.05


def encode_instance(rgb_crop: np.ndarray, choose: np.ndarray, points: np.ndarray,
                    spec: ClassifierSpec) -> tuple[np.ndarray, np.ndarray]:
    """The classifier's inputs for one instance.

    Args:
        rgb_crop: (3, S, S) float32, the normalised colour crop (:func:`colour_crop`).
        choose: (n,) int, the points' flat indices into the S x S crop.
        points: (n, 3) float32, their camera-frame positions, metres.

    Returns:
        image (5, S, S) float32 and shape (3,) float32 (the contract above).
    """
    s = spec.crop_size
    silhouette = np.zeros(s * s, np.float32)
    silhouette[choose] = 1.0
    z = points[:, 2]
    # Offset by DEPTH_CLIP + 1 so that every point is positive and the dilation's maximum
    # fills the crop pixels between points without mixing in the empty ones (0).
    rel = np.clip((z - np.median(z)) / spec.depth_unit_m, -DEPTH_CLIP, DEPTH_CLIP) + DEPTH_CLIP + 1
    depth = np.zeros(s * s, np.float32)
    depth[choose] = rel
    depth = cv2.dilate(depth.reshape(s, s), _DILATE)
    image = np.empty((5, s, s), np.float32)
    image[:3] = rgb_crop
    image[3] = cv2.dilate(silhouette.reshape(s, s), _DILATE)
    image[4] = np.where(depth > 0, depth - (DEPTH_CLIP + 1), 0.0)
    centred = points.astype(np.float64) - points.mean(axis=0)
    eig = np.linalg.eigvalsh(centred.T @ centred / len(points))[::-1]
    shape = np.sqrt(np.clip(eig, 0.0, None)) * 10.0
    return image, shape.astype(np.float32)


def instance_inputs(rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray,
                    bbox: tuple[int, int, int, int], intrinsics: Intrinsics,
                    spec: ClassifierSpec, *, max_window: int = 440
                    ) -> tuple[np.ndarray, np.ndarray] | None:
    """:func:`encode_instance` of one detected instance of a frame, from DeformNet's own
    pre-processing with evenly spaced points; None with fewer than MIN_POINTS valid pixels
    (DeformNet does not see it either).

    Args:
        rgb: (H, W, 3) uint8 RGB; depth_m: (H, W) metres (0 = missing); mask: (H, W) bool.
        bbox: (y1, x1, y2, x2), px.
    """
    inst, _ = prepare_instance(rgb, depth_m, mask, bbox, intrinsics, None, n_pts=spec.n_pts,
                               crop_size=spec.crop_size, max_window=max_window)
    if inst is None:
        return None
    return encode_instance(inst.rgb, inst.choose, inst.points, spec)


def softmax(logits: np.ndarray) -> np.ndarray:
    """Row-wise softmax of (B, C) logits."""
    z = np.exp(logits - logits.max(axis=1, keepdims=True))
    return z / z.sum(axis=1, keepdims=True)


class InstanceClassifier:
    """A loaded instance classifier.

    Args:
        opened: the model file opened by :func:`spdpose.runtime.onnx_session.open_model`.
    """

    def __init__(self, opened: OpenedModel):
        self.path, self._session, self.sha256 = opened.path, opened.session, opened.sha256
        meta = opened.require_metadata(REQUIRED_METADATA, "classifier")
        try:
            contract = int(meta["spdpose.contract"])
            self.categories: list[str] = [str(c) for c in json.loads(meta["spdpose.categories"])]
            self.spec = ClassifierSpec(int(meta["spdpose.crop_size"]), int(meta["spdpose.n_pts"]),
                                       float(meta["spdpose.depth_unit_m"]))
        except (ValueError, TypeError) as err:
            raise InputError(self.path, f"malformed classifier metadata ({err})") from None
        if contract > CONTRACT_VERSION:
            raise InputError(self.path, f"classifier contract {contract} is newer than this "
                             f"spdpose supports ({CONTRACT_VERSION}); upgrade spdpose")
        unknown = sorted(set(self.categories) - set(CATEGORIES))
        if unknown or not self.categories:
            raise InputError(self.path, f"classifier knows unknown categories {unknown}")
        if not (8 <= self.spec.crop_size <= 512 and 1 <= self.spec.n_pts <= 65536
                and self.spec.depth_unit_m > 0):
            raise InputError(self.path, "classifier crop_size/n_pts/depth_unit_m out of range")
        inputs = [i.name for i in self._session.get_inputs()]
        outputs = {o.name for o in self._session.get_outputs()}
        if inputs != list(INPUT_NAMES) or OUTPUT_NAME not in outputs:
            raise InputError(self.path, f"classifier inputs {inputs} / outputs {sorted(outputs)} "
                             f"do not match the contract {list(INPUT_NAMES)} -> {OUTPUT_NAME}")
        self.name = meta.get("spdpose.name", self.path.stem)

    def info(self) -> dict:
        """Model identity for result documents."""
        return {"kind": KIND, "name": self.name, "path": str(self.path), "sha256": self.sha256,
                "categories": list(self.categories)}

    def probabilities(self, images: np.ndarray, shapes: np.ndarray) -> np.ndarray:
        """Category probabilities (B, n_cat) of encoded instances (B, 5, S, S) and (B, 3)."""
        (logits,) = self._session.run([OUTPUT_NAME], {INPUT_NAMES[0]: images.astype(np.float32),
                                                      INPUT_NAMES[1]: shapes.astype(np.float32)})
        return softmax(np.asarray(logits, np.float64))

    def classify(self, rgb: np.ndarray, depth_m: np.ndarray, intrinsics: Intrinsics,
                 detections: list[Detection], foreground: list[float]) -> list[Detection]:
        """The detections with the classifier's category; score = foreground x its probability.

        Args:
            rgb: (H, W, 3) uint8 RGB; depth_m: (H, W) metres.
            detections: the segmenter's, full-resolution masks.
            foreground: per detection, the segmenter's mean foreground probability over it.

        Returns:
            Detections in the same order (those with too few valid pixels keep the segmenter's
            category and score).
        """
        encoded = [instance_inputs(rgb, depth_m, d.mask, d.bbox, intrinsics, self.spec)
                   for d in detections]
        rows = [i for i, e in enumerate(encoded) if e is not None]
        if not rows:
            return list(detections)
        prob = self.probabilities(np.stack([encoded[i][0] for i in rows]),
                                  np.stack([encoded[i][1] for i in rows]))
        out = list(detections)
        for row, i in enumerate(rows):
            cat = int(prob[row].argmax())
            out[i] = replace(detections[i], category=self.categories[cat],
                             score=float(foreground[i] * prob[row, cat]))
        return out


def load_classifier(path: str | Path, threads: int = 0) -> InstanceClassifier:
    """Open an instance classifier file."""
    return InstanceClassifier(open_model(path, KIND, "an instance classifier", threads=threads))
