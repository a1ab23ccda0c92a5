"""Writing results: the frame JSON, PLY reconstructions and the overlay image.

Everything of a frame is rendered in memory first, then written under temporary names and
renamed, the JSON last: a frame's JSON exists only when all of its files are complete, and an
error never leaves a half-written file behind.
"""

from __future__ import annotations

import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from spdpose.errors import InputError
from spdpose.geometry.camera import Intrinsics, project
from spdpose.io.results import FrameResult, ObjectResult

_STEM_SUFFIX = re.compile(r"[_-](color|colour|rgb)$", re.IGNORECASE)


def frame_stem(rgb_path: str | Path) -> str:
    """A frame's output name: the colour file's stem without a trailing ``_color``/``_rgb``.

    >>> frame_stem("scene/0002_color.png")
    '0002'
    """
    stem = Path(rgb_path).stem
    return _STEM_SUFFIX.sub("", stem) or stem


def ply_bytes(points: np.ndarray, colors: np.ndarray | None = None) -> bytes:
    """A binary little-endian PLY point cloud.

    Args:
        points: (N, 3) float, written as float32.
        colors: (N, 3) uint8 RGB, optional.
    """
    pts = np.ascontiguousarray(points, dtype="<f4")
    header = ["ply", "format binary_little_endian 1.0", "comment spdpose reconstruction",
              f"element vertex {pts.shape[0]}", "property float x", "property float y",
              "property float z"]
    if colors is not None:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header.append("end_header")
    head = ("\n".join(header) + "\n").encode("ascii")
    if colors is None:
        return head + pts.tobytes()
    rec = np.empty(pts.shape[0], dtype=[("p", "<f4", 3), ("c", "u1", 3)])
    rec["p"] = pts
    rec["c"] = np.asarray(colors, np.uint8)
    return head + rec.tobytes()


def read_ply_points(path: str | Path) -> np.ndarray:
    """Read back the (N, 3) float32 vertices of a PLY written by :func:`ply_bytes`."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    n = int(next(h for h in header if h.startswith("element vertex")).split()[-1])
    colour = any(h.endswith("red") for h in header)
    dtype = [("p", "<f4", 3), ("c", "u1", 3)] if colour else [("p", "<f4", 3)]
    return np.frombuffer(data[end:], dtype=dtype, count=n)["p"].copy()


def box_corners(nocs_size: np.ndarray) -> np.ndarray:
    """(8, 3) corners of the NOCS-frame box of a given size, centred at the origin."""
    half = np.asarray(nocs_size, np.float64) / 2.0
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return signs * half


_EDGES = [(0, 1), (0, 2), (1, 3), (2, 3), (4, 5), (4, 6), (5, 7), (6, 7),
          (0, 4), (1, 5), (2, 6), (3, 7)]
_PALETTE = [(230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48),
            (145, 30, 180), (70, 240, 240), (240, 50, 230)]


def draw_overlay(rgb: np.ndarray, objects: list[ObjectResult], intrinsics: Intrinsics,
                 masks: list[np.ndarray] | None = None) -> np.ndarray:
    """The colour image with each object's projected 3D box, axes and category, and the outline
    of its instance mask when ``masks`` (one (H, W) bool per object) are given.

    Args:
        rgb: (H, W, 3) uint8 RGB.

    Returns:
        (H, W, 3) uint8 RGB.
    """
    img = np.ascontiguousarray(rgb.copy())
    for k, mask in enumerate(masks or []):
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL,
                                       cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, contours, -1, _PALETTE[k % len(_PALETTE)], 1, cv2.LINE_AA)
    for k, obj in enumerate(objects):
        colour = _PALETTE[k % len(_PALETTE)]
        sRT = obj.sRT
        corners = box_corners(obj.nocs_size) @ sRT[:3, :3].T + sRT[:3, 3]
        if obj.status != "ok" or (corners[:, 2] <= 1e-3).any():
            x1, y1, x2, y2 = obj.bbox
            cv2.rectangle(img, (x1, y1), (x2 - 1, y2 - 1), colour, 1, cv2.LINE_AA)
        else:
            uv = np.round(project(corners, intrinsics)).astype(np.int32)
            for a, b in _EDGES:
                cv2.line(img, tuple(int(v) for v in uv[a]), tuple(int(v) for v in uv[b]), colour, 2,
                         cv2.LINE_AA)
            half = float(np.max(obj.nocs_size)) / 2.0
            axes = np.array([[0, 0, 0], [half, 0, 0], [0, half, 0], [0, 0, half]])
            auv = np.round(project(axes @ sRT[:3, :3].T + sRT[:3, 3], intrinsics)).astype(np.int32)
            for j, axis_colour in enumerate([(255, 0, 0), (0, 255, 0), (0, 0, 255)], start=1):
                cv2.line(img, tuple(int(v) for v in auv[0]), tuple(int(v) for v in auv[j]),
                         axis_colour, 2, cv2.LINE_AA)
        x1, y1 = obj.bbox[0], max(obj.bbox[1] - 4, 10)
        cv2.putText(img, f"{obj.category} {obj.instance_id}", (x1, y1), cv2.FONT_HERSHEY_SIMPLEX,
                    0.45, colour, 1, cv2.LINE_AA)
    return img


@dataclass(frozen=True)
class OutputOptions:
    """What to write for a frame besides its JSON.

    Attributes:
        ply: write one PLY per reconstructed object.
        ply_frame: ``nocs`` (model frame, NOCS units) or ``camera`` (posed and scaled, metres).
        overlay: write ``<stem>_overlay.png``.
        masks: write the detections' instance masks as ``<stem>_mask.png`` (the NOCS
            convention: the instance id in the red channel, 255 elsewhere).
    """

    ply: bool = True
    ply_frame: str = "nocs"
    overlay: bool = False
    masks: bool = False


def instance_mask_png(masks: list[tuple[int, np.ndarray]], shape: tuple[int, int]) -> bytes:
    """A NOCS-convention instance-id PNG (3 channels, the id in red, 255 where no instance;
    an earlier instance keeps a pixel two masks share).

    Args:
        masks: (instance id 1..254, (H, W) bool) per instance; shape: (H, W).
    """
    ids = np.full(shape, 255, np.uint8)
    for inst, mask in reversed(masks):
        ids[mask] = inst
    img = np.full(shape + (3,), 255, np.uint8)
    img[..., 2] = ids  # OpenCV writes BGR: channel 2 is red
    ok, png = cv2.imencode(".png", img)
    if not ok:
        raise InputError(None, "could not encode the instance mask image")
    return png.tobytes()


def umask_mode() -> int:
    """The permission bits a plainly created file gets (mkstemp would give 0600)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _check_out_dir(out_dir: Path) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(out_dir, "output path exists and is not a folder")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(out_dir, f"cannot create the output folder ({err.strerror})") from None
    if not os.access(out_dir, os.W_OK | os.X_OK):
        raise InputError(out_dir, "output folder is not writable")


def render_outputs(result: FrameResult, options: OutputOptions, rgb: np.ndarray | None,
                   intrinsics: Intrinsics, masks: list[np.ndarray] | None = None
                   ) -> dict[str, bytes]:
    """All files of a frame as ``{file name: bytes}``, the JSON last. Sets each object's
    ``reconstruction`` to its PLY's file name (relative to the output folder).

    Args:
        masks: the objects' instance masks ((H, W) bool, in the objects' order): outlined on
            the overlay and, with ``options.masks``, written as ``<stem>_mask.png``.
    """
    if options.ply_frame not in ("nocs", "camera"):
        raise InputError("--ply-frame", f"must be 'nocs' or 'camera', got {options.ply_frame!r}")
    files: dict[str, bytes] = {}
    for obj in result.objects:
        obj.reconstruction = None
        if options.ply and obj.shape is not None:
            name = f"{result.stem}_{obj.instance_id}_{obj.category}.ply"
            pts = obj.shape if options.ply_frame == "nocs" else (
                obj.shape.astype(np.float64) @ obj.sRT[:3, :3].T + obj.sRT[:3, 3])
            files[name] = ply_bytes(pts)
            obj.reconstruction = name
    if masks is not None and len(masks) != len(result.objects):
        masks = None  # not the objects' masks: nothing to outline or write
    if options.overlay and rgb is not None:
        ok, png = cv2.imencode(".png", cv2.cvtColor(
            draw_overlay(rgb, result.objects, intrinsics, masks), cv2.COLOR_RGB2BGR))
        if not ok:
            raise InputError(None, "could not encode the overlay image")
        files[f"{result.stem}_overlay.png"] = png.tobytes()
    if options.masks and masks is not None and rgb is not None:
        # NOCS ids are 1..254 (255 is the background): others get their position instead.
        files[f"{result.stem}_mask.png"] = instance_mask_png(
            [(obj.instance_id if 1 <= obj.instance_id <= 254 else k + 1, m)
             for k, (obj, m) in enumerate(zip(result.objects, masks, strict=True))],
            rgb.shape[:2])
    files[f"{result.stem}.json"] = result.to_json().encode("utf-8")
    return files


def write_files_atomically(out_dir: str | Path, files: dict[str, bytes]) -> list[Path]:
    """Write every file under a temporary name, then rename them in order.

    Returns:
        The final paths, in the order given.
    """
    out_dir = Path(out_dir)
    _check_out_dir(out_dir)
    staged: list[tuple[Path, Path]] = []
    mode = umask_mode()
    try:
        for name, data in files.items():
            fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".part", dir=out_dir)
            staged.append((Path(tmp), out_dir / name))
            with os.fdopen(fd, "wb") as fh:
                fh.write(data)
                fh.flush()
                os.fsync(fh.fileno())
            os.chmod(tmp, mode)
    except OSError as err:
        for tmp, _ in staged:
            tmp.unlink(missing_ok=True)
        raise InputError(out_dir, f"cannot write output ({err.strerror or err})") from None
    for tmp, final in staged:
        os.replace(tmp, final)
    return [final for _, final in staged]
