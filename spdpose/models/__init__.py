"""Bundled model files (shipped as package data): the light DeformNet, the light RGB-D
segmenter and the instance classifiers (the segmenter's and the geometric detector's) trained
by spdpose on synthetic scenes (model card: models/README.md).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

DEFAULT_DEFORMNET = "deformnet_lite.onnx"
DEFAULT_SEGMENTER = "segmenter_lite.onnx"
DEFAULT_CLASSIFIER = "classifier_lite.onnx"
DEFAULT_GEOMETRIC_CLASSIFIER = "classifier_geometric.onnx"


def _bundled(name: str) -> Path | None:
    path = Path(str(resources.files("spdpose.models").joinpath(name)))
    return path if path.is_file() else None


def default_deformnet() -> Path | None:
    """Path of the bundled default DeformNet, or None when this installation has none."""
    return _bundled(DEFAULT_DEFORMNET)


def default_segmenter() -> Path | None:
    """Path of the bundled default segmenter, or None when this installation has none."""
    return _bundled(DEFAULT_SEGMENTER)


def default_classifier() -> Path | None:
    """Path of the bundled instance classifier of the RGB-D segmenter, or None when this
    installation has none.
    """
    return _bundled(DEFAULT_CLASSIFIER)


def default_geometric_classifier() -> Path | None:
    """Path of the bundled instance classifier of the geometric detector (trained also on that
    detector's own proposals, scenery among them), or None when this installation has none.
    """
    return _bundled(DEFAULT_GEOMETRIC_CLASSIFIER)


def bundled_models() -> list[Path]:
    """All ONNX files shipped in the package, sorted by name."""
    folder = Path(str(resources.files("spdpose.models")))
    return sorted(folder.glob("*.onnx"))
