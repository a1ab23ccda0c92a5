from __future__ import annotations

from pathlib import Path

import pytest

from spdpose.geometry.camera import PRESETS
from spdpose.io.nocs_files import read_instance_mask
from spdpose.pipeline.preprocess import mask_bbox

from .onnx_models import build_colour_segmenter, build_tiny_deformnet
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


@pytest.fixture(scope="session")
def scene_segmenter(box_scene, tmp_path_factory) -> Path:
    """A segmenter-contract model that finds the box scene's laptop, mug and can."""
    ids = read_instance_mask(box_scene["mask"])
    boxes = []
    for k in range(1, 5):
        y1, x1, y2, x2 = mask_bbox(ids == k)
        boxes.append([x1, y1, x2, y2])
    path = tmp_path_factory.mktemp("seg") / "seg.onnx"
    # labels: 5 laptop, 6 mug, 4 can, 99 unmapped (dropped although it scores best)
    build_colour_segmenter(path, [40, 80, 120, 160], boxes, [5, 6, 4, 99], [0.95, 0.9, 0.8, 0.99],
                           {"4": "can", "5": "laptop", "6": "mug"}, 480, 640)
    return path
