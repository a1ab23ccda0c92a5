"""The per-frame pipeline: pre-processing, the DeformNet session, RANSAC-Umeyama fits and
refinement (`predictor.Predictor`), and one frame from its files to its outputs (`jobs`).

``from spdpose.pipeline import Predictor, Frame, load_frame`` keeps working; the names are
imported on first use so that the detectors can use :mod:`spdpose.pipeline.preprocess`
without loading the whole pipeline.
"""

from __future__ import annotations

import importlib

_LAZY = {"Predictor": "predictor", "Frame": "predictor", "load_frame": "predictor"}

__all__ = list(_LAZY)


def __getattr__(name: str):
    """Import the pipeline's public names lazily."""
    if name in _LAZY:
        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
