"""spdpose: category-level 6D pose, metric size and shape from one RGB-D image (SPD, ECCV 2020).

The Python API (imported on first use, so ``import spdpose`` stays cheap)::

    from spdpose import Predictor, load_frame, detections_from_files, preset
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

from spdpose.errors import InputError, SpdposeError  # noqa: E402

_LAZY = {
    "Predictor": "spdpose.pipeline",
    "Frame": "spdpose.pipeline",
    "load_frame": "spdpose.pipeline",
    "FrameFiles": "spdpose.jobs",
    "predict_files": "spdpose.jobs",
    "Detection": "spdpose.detections",
    "detections_from_files": "spdpose.detections",
    "OnnxSegmenter": "spdpose.segment",
    "load_detections": "spdpose.segment",
    "Intrinsics": "spdpose.camera",
    "preset": "spdpose.camera",
    "load_intrinsics": "spdpose.camera",
    "FrameResult": "spdpose.results",
    "ObjectResult": "spdpose.results",
    "DeformNetSession": "spdpose.deformnet",
    "ransac_umeyama": "spdpose.align",
    "ransac_umeyama_many": "spdpose.align",
}

__all__ = ["__version__", "InputError", "SpdposeError", *_LAZY]


def __getattr__(name: str):
    """Import the public API lazily."""
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'spdpose' has no attribute {name!r}")
