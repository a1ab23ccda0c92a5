"""Analytic test scenes: oriented boxes ray-cast exactly, with their NOCS maps and masks."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from spdpose.geometry.camera import Intrinsics
from spdpose.io.nocs_files import encode_nocs_map


@dataclass
class Box:
    """A box-shaped object: NOCS extent (diagonal 1), pose NOCS -> camera."""

    category: str
    extent: np.ndarray  # (3,) NOCS units
    scale: float        # m per NOCS unit
    rotation: np.ndarray
    translation: np.ndarray


def rotation_xyz(ax: float, ay: float, az: float) -> np.ndarray:
    """Rotation from Euler angles in degrees (x, then y, then z)."""
    a, b, c = np.radians([ax, ay, az])
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    ry = np.array([[np.cos(b), 0, np.sin(b)], [0, 1, 0], [-np.sin(b), 0, np.cos(b)]])
    rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    return rz @ ry @ rx


def render(boxes: list[Box], intr: Intrinsics, height: int, width: int):
    """Exact ray casting. Returns depth (H, W) metres, NOCS coords (H, W, 3), ids (H, W) with 0
    for background and k + 1 for boxes[k]."""
    v, u = np.mgrid[0:height, 0:width].astype(np.float64)
    d = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], axis=-1)
    best = np.full((height, width), np.inf)
    coords = np.zeros((height, width, 3))
    ids = np.zeros((height, width), np.int32)
    for k, b in enumerate(boxes):
        o = b.rotation.T @ (-b.translation) / b.scale
        dd = d @ b.rotation / b.scale  # R^T d / s for each pixel
        half = b.extent / 2.0
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-half - o) / dd
            t2 = (half - o) / dd
        tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
        hit = (tmax >= tmin) & (tmin > 0) & (tmin < best)
        best[hit] = tmin[hit]
        coords[hit] = o + tmin[hit, None] * dd[hit]
        ids[hit] = k + 1
    depth = np.where(np.isfinite(best), best, 0.0)  # ray z component is 1: t is the depth
    return depth, coords, ids


def write_frame(folder: Path, stem: str, boxes: list[Box], intr: Intrinsics, height: int = 480,
                width: int = 640, *, seed: int = 0) -> dict:
    """Render and write a NOCS-layout frame with intrinsics.json. Returns the paths."""
    folder.mkdir(parents=True, exist_ok=True)
    depth, coords, ids = render(boxes, intr, height, width)
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 255, size=(height, width, 3), dtype=np.uint8)
    for k in range(len(boxes)):
        rgb[ids == k + 1] = (40 * (k + 1) % 255, 200, 90)
    paths = {
        "rgb": folder / f"{stem}_color.png",
        "depth": folder / f"{stem}_depth.png",
        "mask": folder / f"{stem}_mask.png",
        "coord": folder / f"{stem}_coord.png",
        "meta": folder / f"{stem}_meta.txt",
        "intrinsics": folder / "intrinsics.json",
    }
    cv2.imwrite(str(paths["rgb"]), rgb[:, :, ::-1])
    cv2.imwrite(str(paths["depth"]), np.round(depth * 1000).astype(np.uint16))
    mask = np.full((height, width, 3), 255, np.uint8)
    mask[:, :, 2] = np.where(ids > 0, ids, 255)
    cv2.imwrite(str(paths["mask"]), mask)
    cv2.imwrite(str(paths["coord"]), encode_nocs_map(coords, ids > 0))
    from spdpose.categories import class_id

    paths["meta"].write_text("".join(f"{k + 1} {class_id(b.category)} model_{k}\n"
                                     for k, b in enumerate(boxes)))
    paths["intrinsics"].write_text(json.dumps(intr.to_dict()))
    return paths


def unit_extent(x: float, y: float, z: float) -> np.ndarray:
    """Box extent with diagonal 1 in the proportions x:y:z."""
    e = np.array([x, y, z], np.float64)
    return e / np.linalg.norm(e)


def standard_scene() -> list[Box]:
    """Four boxes of known pose: two asymmetric, two symmetric categories."""
    return [
        Box("laptop", unit_extent(0.8, 0.5, 0.6), 0.35, rotation_xyz(-30, 40, 10),
            np.array([-0.18, 0.05, 0.9])),
        Box("mug", unit_extent(0.6, 0.7, 0.5), 0.14, rotation_xyz(-50, -30, 5),
            np.array([0.15, 0.08, 0.75])),
        Box("can", unit_extent(0.5, 0.8, 0.5), 0.15, rotation_xyz(-40, 20, 0),
            np.array([0.05, -0.12, 0.8])),
        Box("camera", unit_extent(0.7, 0.5, 0.55), 0.16, rotation_xyz(-35, 120, -10),
            np.array([0.2, -0.1, 1.0])),
    ]


def copy_with_blank_depth(src: Path, dst: Path, stem: str) -> Path:
    """A copy of a scene folder in which frame ``stem`` has no valid depth pixel (as a synthetic
    camera nearer to everything than the sensor's range gives)."""
    import shutil

    shutil.copytree(src, dst)
    depth = cv2.imread(str(dst / f"{stem}_depth.png"), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(dst / f"{stem}_depth.png"), np.zeros_like(depth))
    return dst
