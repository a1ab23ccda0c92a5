"""The detector a frame gets when it brings no detections: the geometric one, falling back to
the bundled RGB-D segmenter when the depth shows no support plane.

On real frames the bundled segmenter, trained on procedural scenes, finds about one object in
thirteen; the geometric detector (:mod:`spdpose.detect.geometric`) needs no training and finds
what stands on the table (``benchmarks/detect_real.py``). Without a table it finds nothing, so
the segmenter takes over and the result says so in its warnings.
"""

from __future__ import annotations

import numpy as np

from spdpose.detect.choice import DETECTORS
from spdpose.detect.detection import Detection, Segmenter
from spdpose.detect.geometric import GeometricDetector, NoSupportPlane
from spdpose.detect.registry import open_segmenter
from spdpose.errors import InputError
from spdpose.geometry.camera import Intrinsics
from spdpose.models import default_segmenter

NO_PLANE_WARNING = ("no support plane (table) found in the depth, so the geometric detector "
                    "found nothing; detected with the bundled segmenter instead")


class GeometricWithFallback:
    """The geometric detector; on a frame without a support plane, the bundled segmenter
    (opened on first need). Implements the
    :class:`spdpose.detect.detection.Segmenter` protocol.

    Attributes:
        warnings: what the last :meth:`detect` has to tell (the fallback), for the result.
    """

    needs_depth = True

    def __init__(self, threads: int = 0):
        self.geometric = GeometricDetector(threads=threads)
        self.default_score_threshold = self.geometric.default_score_threshold
        self.threads = threads
        self.warnings: list[str] = []
        self._fallback: Segmenter | None = None
        self._used_fallback = False

    def fallback(self) -> Segmenter:
        """The bundled segmenter (opened once)."""
        if self._fallback is None:
            path = default_segmenter()
            if path is None:
                raise InputError(None, "no support plane found and no bundled segmenter to fall "
                                 "back to: pass --masks or --detections")
            self._fallback = open_segmenter(path, threads=self.threads)
        return self._fallback

    def info(self) -> dict:
        """Detector identity for result documents (the fallback's when the last frame used it)."""
        info = self.geometric.info()
        if self._used_fallback and self._fallback is not None:
            info["fallback"] = self._fallback.info()
        return info

    def detect(self, rgb: np.ndarray, depth_m: np.ndarray | None = None, *,
               score_threshold: float | None = None, max_objects: int | None = None,
               intrinsics: Intrinsics | None = None) -> list[Detection]:
        """Detections of one frame, best first (the geometric detector's, else the fallback's).

        ``score_threshold`` equal to this detector's default (what callers pass when the user
        gave none) means the fallback's own default.
        """
        self.warnings = []
        self._used_fallback = False
        try:
            return self.geometric.detect(rgb, depth_m, score_threshold=score_threshold,
                                         max_objects=max_objects, intrinsics=intrinsics)
        except NoSupportPlane:
            self.warnings.append(NO_PLANE_WARNING)
            self._used_fallback = True
            own = score_threshold is None or score_threshold == self.default_score_threshold
            return self.fallback().detect(rgb, depth_m, score_threshold=None if own else
                                          score_threshold, max_objects=max_objects,
                                          intrinsics=intrinsics)


def open_detector(name: str, threads: int = 0) -> Segmenter:
    """A detector by its ``--detector`` name (:data:`DETECTORS`).

    Raises:
        InputError: an unknown name, or no bundled segmenter for ``segmenter``.
    """
    if name == "geometric":
        return GeometricWithFallback(threads=threads)
    if name == "segmenter":
        path = default_segmenter()
        if path is None:
            raise InputError("--detector", "this installation has no bundled segmenter")
        return open_segmenter(path, threads=threads)
    raise InputError("--detector", f"unknown detector {name!r} (known: {', '.join(DETECTORS)})")
