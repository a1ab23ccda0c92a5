"""A proposal's category from its metric geometry and the instance classifier.

The instance classifier (:mod:`spdpose.detect.classifier`) was trained on synthetic scenes; on
real frames it confuses categories whose colour and silhouette look alike (a can and a
bottle, a tall cup and a camera). What transfers from synthetic to real is metric size: a can is
a hand's width across, a bowl is wide and low, a laptop is tens of centimetres wide. Each
category gets a likelihood from the proposal's height over the table and its footprint's
width, and the category is the one of the largest product of the classifier's probability and
that likelihood; a proposal that no category explains (a book, a box, a board) gets a low
score and is rejected by the detector's threshold.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.detect.classifier import InstanceClassifier, instance_inputs
from spdpose.detect.detection import Detection
from spdpose.geometry.camera import Intrinsics


@dataclass(frozen=True)
class SizeWindow:
    """The sizes an upright object of a category has, m.

    Attributes:
        height: (low, high) of its top over the table.
        width: (low, high) of its footprint's diameter (what the camera sees of it).
        aspect: (low, high) of height / width.
    """

    height: tuple[float, float]
    width: tuple[float, float]
    aspect: tuple[float, float]


#: Upright objects of the six categories: the NOCS REAL275 objects and the synthetic scenes'
#: scale ranges (``spdpose.synth.scene.SCALE_RANGE_M``, box diagonals), with room for partial
#: views (a footprint seen from one side is narrower than the object).
SIZES: dict[str, SizeWindow] = {
    "bottle": SizeWindow((0.14, 0.36), (0.04, 0.13), (1.3, 8.0)),
    "bowl": SizeWindow((0.03, 0.12), (0.09, 0.27), (0.15, 0.8)),
    "camera": SizeWindow((0.05, 0.17), (0.07, 0.21), (0.35, 1.8)),
    "can": SizeWindow((0.06, 0.21), (0.04, 0.11), (1.0, 4.5)),
    "laptop": SizeWindow((0.10, 0.36), (0.17, 0.55), (0.2, 1.5)),
    "mug": SizeWindow((0.05, 0.16), (0.06, 0.18), (0.4, 1.9)),
}

#: The size likelihood never falls below this: the size vetoes no category alone (a partial
#: view can look smaller or wider than the object), it tips the classifier's close calls.
FLOOR = 0.15

#: How far (as a fraction of the violated bound) a size may lie outside its window for the
#: likelihood to fall to exp(-1/2).
SOFTNESS = 0.2


def window_likelihood(value: float, bounds: tuple[float, float]) -> float:
    """1 inside ``bounds``, a Gaussian fall-off (relative width :data:`SOFTNESS`) outside."""
    low, high = bounds
    if value < low:
        excess = (low - value) / (SOFTNESS * low)
    elif value > high:
        excess = (value - high) / (SOFTNESS * high)
    else:
        return 1.0
    return float(np.exp(-0.5 * excess * excess))


def size_likelihoods(height_m: float, width_m: float) -> np.ndarray:
    """(n_cat,) likelihood of each category (:data:`CATEGORIES` order) for an upright object
    whose top is ``height_m`` over the table and whose footprint is ``width_m`` across.
    """
    aspect = height_m / max(width_m, 1e-3)
    fit = np.array([window_likelihood(height_m, SIZES[c].height)
                    * window_likelihood(width_m, SIZES[c].width)
                    * window_likelihood(aspect, SIZES[c].aspect) for c in CATEGORIES])
    return FLOOR + (1.0 - FLOOR) * fit


def classifier_probabilities(classifier: InstanceClassifier, rgb: np.ndarray,
                             depth_m: np.ndarray, intrinsics: Intrinsics,
                             detections: list[Detection]) -> np.ndarray:
    """(N, n_cat) the classifier's probabilities per detection, in :data:`CATEGORIES` order
    (uniform for an instance with too few valid pixels).
    """
    out = np.full((len(detections), len(CATEGORIES)), 1.0 / len(CATEGORIES))
    encoded = [instance_inputs(rgb, depth_m, d.mask, d.bbox, intrinsics, classifier.spec)
               for d in detections]
    rows = [i for i, e in enumerate(encoded) if e is not None]
    if not rows:
        return out
    prob = classifier.probabilities(np.stack([encoded[i][0] for i in rows]),
                                    np.stack([encoded[i][1] for i in rows]))
    columns = [CATEGORIES.index(c) for c in classifier.categories]
    for row, i in enumerate(rows):
        out[i] = 0.0
        out[i, columns] = prob[row]
    return out


def categorise(probabilities: np.ndarray, likelihoods: np.ndarray
               ) -> list[tuple[str, float]]:
    """(category, score) per proposal: the category of the largest product of the classifier's
    probability and the size likelihood, and that product as the score.

    Args:
        probabilities, likelihoods: (N, n_cat).
    """
    joint = np.asarray(probabilities) * np.asarray(likelihoods)
    best = joint.argmax(axis=1)
    return [(CATEGORIES[int(k)], float(joint[i, k])) for i, k in enumerate(best)]
