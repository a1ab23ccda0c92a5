from __future__ import annotations

from pathlib import Path

import pytest

from spdpose.camera import PRESETS

from .onnx_models import build_tiny_deformnet
from .scenes import standard_scene, write_frame

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture(scope="session")
def tiny_model(tmp_path_factory) -> Path:
    return build_tiny_deformnet(tmp_path_factory.mktemp("models") / "tiny.onnx")


@pytest.fixture(scope="session")
def box_scene(tmp_path_factory) -> dict:
    folder = tmp_path_factory.mktemp("scene")
    boxes = standard_scene()
    paths = write_frame(folder, "0000", boxes, PRESETS["real275"])
    paths["boxes"] = boxes
    return paths


def shared_data(*parts: str) -> Path:
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(f"shared data {path} is absent")
    return path
