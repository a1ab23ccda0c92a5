"""Fixtures of the batch tests: a few rendered frames, copied into folders of any size."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from spdpose.geometry.camera import PRESETS

from ..scenes import standard_scene, write_frame

SUFFIXES = ("_color.png", "_depth.png", "_mask.png", "_meta.txt", "_coord.png")
N_SOURCES = 3


@pytest.fixture(scope="session")
def source_frames(tmp_path_factory) -> Path:
    """Three distinct rendered NOCS-layout frames (stems 0000..0002) with intrinsics.json."""
    folder = tmp_path_factory.mktemp("sources")
    for k in range(N_SOURCES):
        boxes = standard_scene()
        for box in boxes:
            box.translation = box.translation + np.array([0.02 * k, -0.01 * k, 0.03 * k])
        write_frame(folder, f"{k:04d}", boxes, PRESETS["real275"], seed=k)
    return folder


def make_folder(sources: Path, dest: Path, n: int, *, start: int = 0) -> Path:
    """``n`` frames ``NNNN_*`` in ``dest``, copies of the sources in turn."""
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy(sources / "intrinsics.json", dest / "intrinsics.json")
    for i in range(start, start + n):
        for suffix in SUFFIXES:
            shutil.copy(sources / f"{i % N_SOURCES:04d}{suffix}", dest / f"{i:04d}{suffix}")
    return dest


@pytest.fixture
def frames(source_frames):
    """A factory: ``frames(dest, n)`` fills ``dest`` with n frames."""
    return lambda dest, n, **kw: make_folder(source_frames, dest, n, **kw)
