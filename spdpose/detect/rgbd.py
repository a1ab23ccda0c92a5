"""The light RGB-D segmenter: per-pixel categories and instance boundaries from one small
network, instances from connected components.

Contract (``spdpose.kind`` = ``segmenter-rgbd``, models/README.md):
    input   ``rgbd`` (1, 5, h, w) float32: the frame resized by ``spdpose.input_scale`` and
            padded (zeros, bottom/right) to multiples of ``spdpose.stride``; channels RGB
            normalised with the ImageNet mean/std, depth relative to the frame's median valid
            depth in units of ``spdpose.depth_unit_m`` (clipped to +-4, 0 where missing), and
            the valid-depth indicator.
    outputs ``class_logits`` (1, 1 + n_cat, h, w): background, then ``spdpose.categories``;
            ``boundary_logits`` (1, 1, h, w): instance-boundary pixels.

Instances: foreground pixels (background probability below one half) that are neither
predicted boundary nor on a depth discontinuity form connected components (the cores);
components below ``min_area`` px (at the network's resolution) are dropped, the other foreground
pixels join the neighbouring core, and each instance takes the category of highest mean
probability over its pixels, which is also its score.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.detect.classifier import InstanceClassifier, load_classifier
from spdpose.detect.detection import Detection
from spdpose.detect.onnx_segmenter import score_threshold_from_metadata
from spdpose.errors import InputError
from spdpose.geometry.camera import Intrinsics
from spdpose.models.info import set_model_metadata
from spdpose.pipeline.preprocess import IMAGENET_MEAN, IMAGENET_STD, mask_bbox
from spdpose.runtime.onnx_session import OpenedModel, open_model

KIND = "segmenter-rgbd"
CONTRACT_VERSION = 1
INPUT_NAME = "rgbd"
OUTPUT_NAMES = ("class_logits", "boundary_logits")
REQUIRED_METADATA = ("spdpose.contract", "spdpose.categories", "spdpose.input_scale",
                     "spdpose.stride", "spdpose.depth_unit_m")
#: Clip of the relative depth channel, in depth units.
DEPTH_CLIP = 4.0
#: Metadata naming the instance classifier that gives each instance its category and score:
#: a file name in the segmenter file's folder.
CLASSIFIER_KEY = "spdpose.classifier"


def companion_model(segmenter: Path, name: str) -> Path:
    """The file ``name`` beside ``segmenter``; a bare file name only, so that a model file
    cannot point elsewhere on the disk.
    """
    if Path(name).name != name or name in (".", ".."):
        raise InputError(segmenter, f"{CLASSIFIER_KEY} must be a file name beside it, not "
                         f"{name!r}")
    path = segmenter.parent / name
    if not path.is_file():
        raise InputError(segmenter, f"its instance classifier {name} is missing beside it")
    return path


@dataclass(frozen=True)
class RgbdInputSpec:
    """How a frame becomes the network input.

    Attributes:
        input_scale: resize factor of the frame (0.5: a 640x480 frame becomes 320x240).
        stride: the input's sides are padded to multiples of this, px.
        depth_unit_m: metres per unit of the relative depth channel.
    """

    input_scale: float = 0.5
    stride: int = 16
    depth_unit_m: float = 0.25

    def network_size(self, height: int, width: int) -> tuple[int, int]:
        """(h, w) of the resized frame before padding, px."""
        return max(1, round(height * self.input_scale)), max(1, round(width * self.input_scale))


@dataclass(frozen=True)
class RgbdMaps:
    """The segmenter network's outputs for one frame, at its resolution (h, w), unpadded.

    Attributes:
        class_logits: (1 + n_cat, h, w) float32: background, then the model's categories.
        boundary_logits: (h, w) float32, instance-boundary logit per pixel.
        small_depth_m: (h, w) float32, the frame's depth resized to (h, w), metres.
    """

    class_logits: np.ndarray
    boundary_logits: np.ndarray
    small_depth_m: np.ndarray


def depth_edges(depth_m: np.ndarray, relative: float = 0.03, absolute_m: float = 0.015
                ) -> np.ndarray:
    """Pixels on a depth discontinuity: a 4-neighbour differs by more than
    ``max(absolute_m, relative * depth)``; missing depth (0) counts as no edge.

    Args:
        depth_m: (h, w) float, metres.

    Returns:
        (h, w) bool.
    """
    d = np.asarray(depth_m, np.float32)
    valid = d > 0
    edge = np.zeros(d.shape, bool)
    for axis in (0, 1):
        diff = np.abs(np.diff(d, axis=axis))
        both = np.logical_and(np.take(valid, range(1, d.shape[axis]), axis=axis),
                              np.take(valid, range(d.shape[axis] - 1), axis=axis))
        near = np.minimum(np.take(d, range(1, d.shape[axis]), axis=axis),
                          np.take(d, range(d.shape[axis] - 1), axis=axis))
        jump = both & (diff > np.maximum(absolute_m, relative * near))
        if axis == 0:
            edge[1:] |= jump
            edge[:-1] |= jump
        else:
            edge[:, 1:] |= jump
            edge[:, :-1] |= jump
    return edge


def resize_frame(rgb: np.ndarray, depth_m: np.ndarray, spec: RgbdInputSpec
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The frame at the network's resolution: colour by area averaging, depth by nearest
    neighbour (so holes and edges stay sharp).

    Args:
        rgb: (H, W, 3) uint8; depth_m: (H, W) float metres.

    Returns:
        (h, w, 3) uint8 and (h, w) float32.
    """
    h, w = spec.network_size(*depth_m.shape)
    small_rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
    small_d = cv2.resize(np.asarray(depth_m, np.float32), (w, h), interpolation=cv2.INTER_NEAREST)
    return small_rgb, small_d


def encode_input(small_rgb: np.ndarray, small_depth_m: np.ndarray, spec: RgbdInputSpec
                 ) -> np.ndarray:
    """The network input of a resized frame, padded to the stride.

    Args:
        small_rgb: (h, w, 3) uint8 RGB; small_depth_m: (h, w) float metres (0 = missing).

    Returns:
        (5, hp, wp) float32.
    """
    h, w = small_depth_m.shape
    hp, wp = -(-h // spec.stride) * spec.stride, -(-w // spec.stride) * spec.stride
    out = np.zeros((5, hp, wp), np.float32)
    colour = (small_rgb.astype(np.float32) / np.float32(255.0) - IMAGENET_MEAN) / IMAGENET_STD
    out[:3, :h, :w] = colour.transpose(2, 0, 1)
    d = np.asarray(small_depth_m, np.float32)
    valid = np.isfinite(d) & (d > 0)
    if valid.any():
        median = float(np.median(d[valid]))
        rel = np.clip((d - median) / spec.depth_unit_m, -DEPTH_CLIP, DEPTH_CLIP)
        out[3, :h, :w] = np.where(valid, rel, 0.0)
    out[4, :h, :w] = valid
    return out


def foreground_cores(class_logits: np.ndarray, boundary_logits: np.ndarray,
                     small_depth_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The per-pixel maps instances are cut from (the rules of :func:`instances_from_logits`).

    Args:
        class_logits: (1 + n_cat, h, w); boundary_logits: (h, w); small_depth_m: (h, w) metres.

    Returns:
        class probabilities (1 + n_cat, h, w) float32; foreground (h, w) bool (background
        probability below one half); cores (h, w) bool (foreground, not predicted boundary, not
        on a depth discontinuity).
    """
    z = class_logits - class_logits.max(axis=0, keepdims=True)
    prob = np.exp(z)
    prob /= prob.sum(axis=0, keepdims=True)
    fg = prob[0] < 0.5
    cores = fg & (boundary_logits <= 0.0) & ~depth_edges(small_depth_m)
    return prob, fg, cores


def instances_from_logits(class_logits: np.ndarray, boundary_logits: np.ndarray,
                          small_depth_m: np.ndarray, *, min_area: int = 20, grow: int = 4
                          ) -> list[tuple[int, float, np.ndarray]]:
    """Instances of one frame at the network's resolution.

    Foreground is where the background probability is below one half, whatever the category:
    its cores (not predicted boundary, not on a depth discontinuity) are connected components
    of at least ``min_area`` px, grown back over the rest of the foreground by ``grow``
    dilation steps. Each instance's category is the one of highest mean probability over its
    pixels (a vote that is far steadier than per-pixel arg-max), and its score is that mean
    probability.

    Args:
        class_logits: (1 + n_cat, h, w); boundary_logits: (h, w) (already cropped to the
            resized frame, without padding).
        small_depth_m: (h, w) metres.

    Returns:
        (category index, score, (h, w) bool mask, foreground) per instance, best score first;
        foreground is the mean probability of not being background over the mask (the sum
        of the category votes, for a second-stage classifier's score).
    """
    prob, fg, cores = foreground_cores(class_logits, boundary_logits, small_depth_m)
    n, comp, stats, _ = cv2.connectedComponentsWithStats(cores.astype(np.uint8), connectivity=4)
    small = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] < min_area)
    comp[np.isin(comp, small)] = 0
    comp[~cores] = 0
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(grow):
        missing = fg & (comp == 0)
        if not missing.any():
            break
        grown = cv2.dilate(comp.astype(np.float32), kernel).astype(np.int32)
        comp = np.where(missing, grown, comp)
    found = []
    for k in range(1, n):
        mask = comp == k
        if not mask.any():
            continue
        votes = prob[1:, mask].mean(axis=1)
        cat = int(votes.argmax())
        found.append((cat, float(votes[cat]), mask, float(votes.sum())))
    found.sort(key=lambda item: -item[1])
    return found


class RgbdSegmenter:
    """A loaded light RGB-D segmenter.

    Args:
        opened: the model file opened by :func:`spdpose.runtime.onnx_session.open_model`.
    """

    def __init__(self, opened: OpenedModel, *, threads: int = 0, use_classifier: bool = True):
        self.path, self._session, self.sha256 = opened.path, opened.session, opened.sha256
        meta = opened.require_metadata(REQUIRED_METADATA, "segmenter")
        try:
            contract = int(meta["spdpose.contract"])
            self.categories: list[str] = [str(c) for c in json.loads(meta["spdpose.categories"])]
            self.spec = RgbdInputSpec(float(meta["spdpose.input_scale"]),
                                      int(meta["spdpose.stride"]),
                                      float(meta["spdpose.depth_unit_m"]))
            self.min_area = int(meta.get("spdpose.min_area", "20"))
        except (ValueError, TypeError) as err:
            raise InputError(self.path, f"malformed segmenter metadata ({err})") from None
        if contract > CONTRACT_VERSION:
            raise InputError(self.path, f"segmenter contract {contract} is newer than this "
                             f"spdpose supports ({CONTRACT_VERSION}); upgrade spdpose")
        unknown = sorted(set(self.categories) - set(CATEGORIES))
        if unknown:
            raise InputError(self.path, f"segmenter knows unknown categories {unknown}")
        if not 0 < self.spec.input_scale <= 4 or self.spec.stride < 1:
            raise InputError(self.path, "segmenter input_scale/stride out of range")
        inputs = [i.name for i in self._session.get_inputs()]
        outputs = {o.name for o in self._session.get_outputs()}
        if inputs != [INPUT_NAME] or not set(OUTPUT_NAMES) <= outputs:
            raise InputError(self.path, f"segmenter inputs {inputs} / outputs {sorted(outputs)} "
                             f"do not match the contract {INPUT_NAME} -> {list(OUTPUT_NAMES)}")
        self.name = meta.get("spdpose.name", self.path.stem)
        self.needs_depth = True
        self.default_score_threshold = score_threshold_from_metadata(meta, self.path)
        # Opened last: a segmenter file that fails its own checks costs no second session.
        self.classifier: InstanceClassifier | None = None
        if use_classifier and meta.get(CLASSIFIER_KEY):
            self.classifier = load_classifier(companion_model(self.path, meta[CLASSIFIER_KEY]),
                                              threads=threads)

    def info(self) -> dict:
        """Model identity for result documents (with the instance classifier's, if any)."""
        info = {"kind": KIND, "name": self.name, "path": str(self.path), "sha256": self.sha256,
                "categories": list(self.categories)}
        if self.classifier is not None:
            info["classifier"] = self.classifier.info()
        return info

    def maps(self, rgb: np.ndarray, depth_m: np.ndarray) -> RgbdMaps:
        """The network's per-pixel outputs for one frame, at its resolution, without padding.

        Args:
            rgb: (H, W, 3) uint8 RGB.
            depth_m: (H, W) float metres (0 = missing).
        """
        small_rgb, small_d = resize_frame(rgb, depth_m, self.spec)
        x = encode_input(small_rgb, small_d, self.spec)[None]
        class_logits, boundary = self._session.run(list(OUTPUT_NAMES), {INPUT_NAME: x})
        h, w = small_d.shape
        return RgbdMaps(class_logits[0, :, :h, :w], boundary[0, 0, :h, :w], small_d)

    def detect(self, rgb: np.ndarray, depth_m: np.ndarray | None = None, *,
               score_threshold: float | None = None, max_objects: int | None = None,
               intrinsics: Intrinsics | None = None) -> list[Detection]:
        """Detections of one frame, best score first.

        Args:
            rgb: (H, W, 3) uint8 RGB.
            depth_m: (H, W) float metres (0 = missing); required.
            intrinsics: the camera; required when the segmenter has an instance classifier
                (its metric-extent input).
            score_threshold: minimum score kept; None: the file's own
                (:attr:`default_score_threshold`, as ``spdpose predict`` uses).
        """
        if score_threshold is None:
            score_threshold = self.default_score_threshold
        if depth_m is None:
            raise InputError(self.path, "this segmenter needs the depth image")
        if self.classifier is not None and intrinsics is None:
            raise InputError(self.path, "this segmenter's instance classifier needs the "
                             "camera intrinsics")
        height, width = depth_m.shape
        out = self.maps(rgb, depth_m)
        found = instances_from_logits(out.class_logits, out.boundary_logits, out.small_depth_m,
                                      min_area=self.min_area)
        dets: list[Detection] = []
        foreground: list[float] = []
        for k, (cat, score, small_mask, fg) in enumerate(found, start=1):
            # With a classifier the score becomes foreground x its probability (<= foreground).
            if (fg if self.classifier is not None else score) < score_threshold:
                continue
            mask = cv2.resize(small_mask.astype(np.uint8), (width, height),
                              interpolation=cv2.INTER_NEAREST).astype(bool)
            bbox = mask_bbox(mask)
            if bbox is None:
                continue
            dets.append(Detection(k, self.categories[cat], score, mask, bbox))
            foreground.append(fg)
            if self.classifier is None and max_objects is not None and len(dets) >= max_objects:
                break
        if self.classifier is None:
            return dets
        dets = self.classifier.classify(rgb, depth_m, intrinsics, dets, foreground)
        dets = sorted((d for d in dets if d.score >= score_threshold), key=lambda d: -d.score)
        return [replace(d, instance_id=k) for k, d in enumerate(dets[:max_objects], start=1)]


def attach_classifier(segmenter: str | Path, classifier: str | Path) -> None:
    """Name ``classifier`` in ``segmenter``'s metadata, so that opening the segmenter opens the
    classifier too. Both must be in one folder (the entry is a bare file name).

    Raises:
        InputError: either file is not of its kind, or they lie in different folders.
    """
    check_attachable(segmenter, classifier)
    load_classifier(classifier)
    set_model_metadata(segmenter, {CLASSIFIER_KEY: Path(classifier).name})


def check_attachable(segmenter: str | Path, classifier: str | Path) -> None:
    """``segmenter`` is an RGB-D segmenter file in the folder ``classifier`` is (or will be)
    written to: what :func:`attach_classifier` needs of it, checkable before training.
    """
    segmenter, classifier = Path(segmenter), Path(classifier)
    open_model(segmenter, KIND, "an RGB-D segmenter")
    if segmenter.resolve().parent != classifier.resolve().parent:
        raise InputError(segmenter, f"must be in the folder of {classifier}")


def load_rgbd_segmenter(path: str | Path, threads: int = 0, *, use_classifier: bool = True
                        ) -> RgbdSegmenter:
    """Open a light RGB-D segmenter file (and the instance classifier its metadata names,
    unless ``use_classifier`` is False).
    """
    return RgbdSegmenter(open_model(path, KIND, "an RGB-D segmenter", threads=threads),
                         threads=threads, use_classifier=use_classifier)
