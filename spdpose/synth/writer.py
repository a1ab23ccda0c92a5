"""Files the generator writes: NOCS-layout frames, JSON labels, intrinsics, PLY meshes.

All writers are deterministic: PNGs through OpenCV with a fixed compression level, JSON with a
fixed key order and floats rounded to 9 significant digits, ``.npy`` through numpy.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from spdpose.geometry.camera import Intrinsics
from spdpose.io.nocs_files import MetaEntry, write_meta
from spdpose.synth.mesh import Mesh

#: Version of the generator; goes into every label (bump when outputs change for a seed).
GENERATOR_VERSION = "1.3"
#: The label document's format tag.
LABEL_FORMAT = "spdpose-synth-label/1"


def round_floats(value: object, digits: int = 9) -> object:
    """Round every float in a JSON-like structure (numpy scalars and arrays included)."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (np.floating, float)):
        f = float(value)
        return float(f"{f:.{digits}g}") if np.isfinite(f) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.bool_,)):
        return bool(value)
    if isinstance(value, dict):
        return {k: round_floats(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [round_floats(v, digits) for v in value]
    return value


def write_json(path: Path, doc: dict) -> None:
    """Write a JSON document deterministically (key order as built, rounded floats)."""
    text = json.dumps(round_floats(doc), indent=1, ensure_ascii=True)
    path.write_text(text + "\n", encoding="utf-8")


def write_intrinsics(folder: Path, intrinsics: Intrinsics, width: int, height: int) -> Path:
    """Write ``intrinsics.json`` (``{fx, fy, cx, cy, width, height}``) into a folder."""
    doc = {"fx": intrinsics.fx, "fy": intrinsics.fy, "cx": intrinsics.cx, "cy": intrinsics.cy,
           "width": width, "height": height}
    path = folder / "intrinsics.json"
    write_json(path, doc)
    return path


def _png(path: Path, image: np.ndarray, level: int) -> None:
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(level)]
    if level <= 3:  # "up" filter + run-length coding: about twice as fast as the defaults
        params += [cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE,
                   cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_UP]
    ok, buf = cv2.imencode(".png", image, params)
    if not ok:  # pragma: no cover - OpenCV failure
        raise OSError(f"{path}: PNG encoding failed")
    path.write_bytes(buf.tobytes())


def write_frame_files(folder: Path, index: int, color_rgb: np.ndarray, depth_mm: np.ndarray,
                      mask_bgr: np.ndarray, coord_bgr: np.ndarray, meta: list[MetaEntry],
                      label: dict, png_level: int = 1, points: np.ndarray | None = None
                      ) -> list[Path]:
    """Write one frame in the NOCS layout plus its JSON label.

    Args:
        folder: the output folder.
        index: frame number (file prefix ``NNNN``).
        color_rgb: (H, W, 3) uint8 RGB.
        depth_mm: (H, W) uint16 millimetres (0 = missing).
        mask_bgr: (H, W, 3) uint8 instance mask, id in channel 2, 255 background.
        coord_bgr: (H, W, 3) uint8 NOCS map as :func:`spdpose.io.nocs_files.encode_nocs_map` gives.
        meta: the ``_meta.txt`` lines.
        label: the ``_label.json`` document.
        png_level: zlib level 0..9 for the PNGs.
        points: optional (N, P, 3) float32 model points per instance (NOCS) for ``_points.npy``.

    Returns:
        The paths written.
    """
    stem = folder / f"{index:04d}"
    paths = [Path(f"{stem}_{s}") for s in ("color.png", "depth.png", "mask.png", "coord.png",
                                            "meta.txt", "label.json")]
    _png(paths[0], np.ascontiguousarray(color_rgb[:, :, ::-1]), png_level)
    _png(paths[1], depth_mm.astype(np.uint16), png_level)
    _png(paths[2], mask_bgr, png_level)
    _png(paths[3], coord_bgr, png_level)
    write_meta(paths[4], meta)
    write_json(paths[5], label)
    if points is not None:
        paths.append(Path(f"{stem}_points.npy"))
        np.save(paths[-1], points.astype(np.float32), allow_pickle=False)
    return paths


def write_ply(path: Path, mesh: Mesh) -> None:
    """Write a binary little-endian PLY (float32 vertices, uint8-counted int32 faces)."""
    v = mesh.vertices.astype("<f4")
    t = mesh.triangles.astype("<i4")
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {v.shape[0]}\nproperty float x\nproperty float y\nproperty float z\n"
        f"element face {t.shape[0]}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    faces = np.empty(t.shape[0], dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"] = 3
    faces["i"] = t
    path.write_bytes(header + v.tobytes() + faces.tobytes())


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a PLY written by :func:`write_ply`: (V, 3) float32 vertices, (F, 3) int32 faces."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    nv = int(next(x for x in header if x.startswith("element vertex")).split()[-1])
    nf = int(next(x for x in header if x.startswith("element face")).split()[-1])
    v = np.frombuffer(data, "<f4", nv * 3, end).reshape(nv, 3)
    faces = np.frombuffer(data, [("n", "u1"), ("i", "<i4", (3,))], nf, end + nv * 12)
    return v.copy(), faces["i"].copy()
