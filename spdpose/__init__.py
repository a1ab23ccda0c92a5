"""spdpose: category-level 6D pose, metric size and shape from one RGB-D image (SPD, ECCV 2020).

The Python API (imported on first use, so ``import spdpose`` stays cheap)::

    from spdpose import Predictor, load_frame, detections_from_files, open_segmenter, preset
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

from spdpose.errors import InputError, SpdposeError  # noqa: E402

_LAZY = {
    "Predictor": "spdpose.pipeline.predictor",
    "Frame": "spdpose.pipeline.predictor",
    "load_frame": "spdpose.pipeline.predictor",
    "FrameFiles": "spdpose.pipeline.jobs",
    "predict_files": "spdpose.pipeline.jobs",
    "Detection": "spdpose.detect.detection",
    "detections_from_files": "spdpose.detect.detection",
    "OnnxSegmenter": "spdpose.detect.onnx_segmenter",
    "open_segmenter": "spdpose.detect.registry",
    "load_detections": "spdpose.detect.files",
    "Intrinsics": "spdpose.geometry.camera",
    "preset": "spdpose.geometry.camera",
    "load_intrinsics": "spdpose.io.intrinsics",
    "FrameResult": "spdpose.io.results",
    "ObjectResult": "spdpose.io.results",
    "DeformNetSession": "spdpose.pipeline.deformnet",
    "ransac_umeyama": "spdpose.geometry.align",
    "ransac_umeyama_many": "spdpose.geometry.align",
}

__all__ = ["__version__", "InputError", "SpdposeError", *_LAZY]


def __getattr__(name: str):
    """Import the public API lazily."""
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'spdpose' has no attribute {name!r}")
