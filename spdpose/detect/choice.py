"""Which detector a frame gets: the names of ``--detector`` and the rule that picks one.

Light on purpose (no Open3D, no onnxruntime): the command line checks the option with it
before anything heavy loads.
"""

from __future__ import annotations

from spdpose.errors import InputError

#: ``--detector`` values: the geometric detector (:mod:`spdpose.detect.geometric`, with the
#: bundled segmenter as its fallback) and the bundled learnt RGB-D segmenter.
DETECTORS = ("geometric", "segmenter")
DEFAULT_DETECTOR = "geometric"


def detector_choice(detector: str | None, segmenter: object | None, own_detections: bool
                    ) -> str | None:
    """Which ``--detector`` runs: the named one; else, without ``--segmenter`` and without the
    frame's own detections (masks, a detections file), :data:`DEFAULT_DETECTOR`; None when
    those give the detections.

    Raises:
        InputError: an unknown name, or ``--detector geometric`` with ``--segmenter``.
    """
    if detector is not None and detector not in DETECTORS:
        raise InputError("--detector", f"unknown detector {detector!r} (known: "
                         f"{', '.join(DETECTORS)})")
    if detector == "geometric" and segmenter is not None:
        raise InputError("--detector", "geometric and --segmenter exclude each other")
    if detector is not None:
        return detector
    if segmenter is not None or own_detections:
        return None
    return DEFAULT_DETECTOR
