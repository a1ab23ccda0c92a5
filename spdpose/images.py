"""Reading colour and depth images, with errors that name the file and the problem."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from spdpose.errors import InputError

#: CAMERA25's encoded depth marks pixels without depth with this value.
CAMERA25_NO_DEPTH = 32001

# Refuse images whose decoded size would not fit comfortably in memory (a 12000x9000 RGB frame).
MAX_PIXELS = 64_000_000


def _check_file(path: Path, what: str) -> None:
    if not path.exists():
        raise InputError(path, f"{what} file not found")
    if not path.is_file():
        raise InputError(path, f"{what} path is not a file")
    if path.stat().st_size == 0:
        raise InputError(path, f"{what} file is empty")


def imread(path: str | Path, flags: int = cv2.IMREAD_UNCHANGED, what: str = "image") -> np.ndarray:
    """``cv2.imread`` that raises InputError instead of returning None.

    Reads through a byte buffer so that paths with spaces or non-ASCII characters work everywhere.
    """
    path = Path(path)
    _check_file(path, what)
    data = np.fromfile(path, dtype=np.uint8)
    header = data[:32].tobytes()
    if header.startswith(b"\x89PNG"):
        # Width and height sit at fixed offsets in a PNG's IHDR; refuse huge frames before decoding.
        w = int.from_bytes(header[16:20], "big")
        h = int.from_bytes(header[20:24], "big")
        if w * h > MAX_PIXELS:
            raise InputError(path, f"{w}x{h} image is larger than {MAX_PIXELS} pixels")
    img = cv2.imdecode(data, flags)
    if img is None or img.size == 0:
        raise InputError(path, f"not a readable {what} (corrupt or unsupported format)")
    return img


def read_rgb(path: str | Path, warnings: list[str] | None = None) -> np.ndarray:
    """Read a colour image (8-bit grey, RGB or RGBA PNG/JPEG).

    16-bit colour is reduced to 8 bits with a warning appended to ``warnings``.

    Returns:
        (H, W, 3) uint8, RGB order.
    """
    img = imread(path, cv2.IMREAD_UNCHANGED, "colour image")
    if img.dtype == np.uint16:
        img = (img.astype(np.uint32) * 255 // 65535).astype(np.uint8)
        if warnings is not None:
            warnings.append(f"{path}: 16-bit colour reduced to 8 bits")
    elif img.dtype != np.uint8:
        raise InputError(path, f"colour image must be 8-bit, got {img.dtype}")
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    elif img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    else:
        raise InputError(path, f"colour image has {img.shape[2]} channels; expected 1, 3 or 4")
    return np.ascontiguousarray(img)


@dataclass
class DepthImage:
    """A depth map in metres.

    Attributes:
        metres: (H, W) float64, metres; 0 where there is no measurement.
        encoding: how the file stored it (``uint16``, ``camera25``, ``npy-float``, ``npy-uint16``).
        warnings: problems worth telling the user that do not stop the run.
    """

    metres: np.ndarray
    encoding: str
    warnings: list[str] = field(default_factory=list)


def decode_camera25_depth(image_bgr: np.ndarray) -> np.ndarray:
    """Decode CAMERA25's 3-channel depth as OpenCV reads it: channel 1 * 256 + channel 2, mm,
    with 32001 meaning "no depth" (returned as 0).

    Args:
        image_bgr: (H, W, 3) uint8.

    Returns:
        (H, W) uint16 millimetres.
    """
    d = image_bgr[:, :, 1].astype(np.int32) * 256 + image_bgr[:, :, 2].astype(np.int32)
    d[d == CAMERA25_NO_DEPTH] = 0
    return d.astype(np.uint16)


def read_depth(path: str | Path, depth_scale: float = 1000.0) -> DepthImage:
    """Read a depth image.

    Accepted: a single-channel uint16 PNG in units of 1/``depth_scale`` m (1000: millimetres;
    TUM: 5000); CAMERA25's 3-channel 8-bit encoding (millimetres); a ``.npy`` array, float in
    metres (NaN and inf are holes) or uint16 in units of 1/``depth_scale`` m.

    Args:
        path: the file.
        depth_scale: units per metre of integer depth.

    Returns:
        A :class:`DepthImage`.
    """
    path = Path(path)
    if not (np.isfinite(depth_scale) and depth_scale > 0):
        raise InputError("--depth-scale", f"must be a positive number, got {depth_scale}")
    if path.suffix.lower() == ".npy":
        _check_file(path, "depth")
        try:
            arr = np.load(path, allow_pickle=False, mmap_mode="r")
        except (ValueError, OSError, EOFError) as err:
            raise InputError(path, f"not a readable .npy array ({err})") from None
        if arr.ndim == 3 and arr.shape[2] == 1:
            arr = arr[:, :, 0]
        if arr.ndim != 2:
            raise InputError(path, f"depth array must be 2-D (H, W), got shape {arr.shape}")
        if arr.shape[0] * arr.shape[1] > MAX_PIXELS:
            raise InputError(path, f"depth array of {arr.shape} is larger than {MAX_PIXELS} pixels")
        if np.issubdtype(arr.dtype, np.floating):
            m = np.array(arr, dtype=np.float64)
            m[~np.isfinite(m)] = 0.0
            if (m < 0).any():
                raise InputError(path, "depth holds negative values")
            encoding = "npy-float"
        elif arr.dtype == np.uint16:
            m = np.asarray(arr, dtype=np.float64) / depth_scale
            encoding = "npy-uint16"
        else:
            raise InputError(
                path, f"depth array must be float (metres) or uint16, got {arr.dtype}"
            )
    else:
        img = imread(path, cv2.IMREAD_UNCHANGED, "depth image")
        if img.ndim == 3 and img.shape[2] >= 3 and img.dtype == np.uint8:
            if int(img[:, :, 1].max()) * 256 > CAMERA25_NO_DEPTH:
                raise InputError(
                    path, "8-bit colour image given as depth (not CAMERA25-encoded depth); "
                    "expected a uint16 depth PNG"
                )
            m = decode_camera25_depth(img[:, :, :3]).astype(np.float64) / 1000.0
            encoding = "camera25"
        elif img.ndim == 3:
            raise InputError(
                path, f"depth must have one channel, got {img.shape[2]} channels of {img.dtype}"
            )
        elif img.dtype == np.uint8:
            raise InputError(path, "8-bit depth; expected uint16 depth (millimetres by default)")
        elif img.dtype == np.uint16:
            m = img.astype(np.float64) / depth_scale
            encoding = "uint16"
        else:
            raise InputError(path, f"unsupported depth type {img.dtype}")
    valid = m > 0
    if not valid.any():
        raise InputError(path, "depth has no valid pixels (all zero or missing)")
    warnings = []
    median = float(np.median(m[valid]))
    if not 0.05 <= median <= 20.0:
        warnings.append(
            f"{path}: median depth {median:.4g} m is implausible; check --depth-scale "
            f"(now {depth_scale:g} units per metre)"
        )
    return DepthImage(m, encoding, warnings)
