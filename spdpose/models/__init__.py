"""Bundled model files (shipped as package data)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

DEFAULT_DEFORMNET = "deformnet_default.onnx"


def default_deformnet() -> Path | None:
    """Path of the bundled default DeformNet, or None when this installation has none."""
    path = Path(str(resources.files("spdpose.models").joinpath(DEFAULT_DEFORMNET)))
    return path if path.is_file() else None


def bundled_models() -> list[Path]:
    """All ONNX files shipped in the package, sorted by name."""
    folder = Path(str(resources.files("spdpose.models")))
    return sorted(folder.glob("*.onnx"))
