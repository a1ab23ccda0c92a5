"""Reading colour and depth images, with errors that name the file and the problem."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np

from spdpose.errors import InputError

#: CAMERA25's encoded depth marks pixels without depth with this value.
CAMERA25_NO_DEPTH = 32001

# Refuse images whose decoded size would not fit comfortably in memory (a 12000x9000 RGB frame).
MAX_PIXELS = 64_000_000

#: Image files larger than this are refused before they are read (a 64-Mpixel 16-bit RGBA PNG
#: stored without compression is 512 MiB).
MAX_IMAGE_BYTES = 1 << 30


def _check_file(path: Path, what: str) -> None:
    if not path.exists():
        raise InputError(path, f"{what} file not found")
    if not path.is_file():
        raise InputError(path, f"{what} path is not a file")
    if path.stat().st_size == 0:
        raise InputError(path, f"{what} file is empty")


#: JPEG start-of-frame markers (baseline, progressive, lossless, ...); not DHT, JPG or DAC.
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def _jpeg_size(fh: BinaryIO) -> tuple[int, int] | None:
    """(width, height) from a JPEG's start-of-frame segment, reading only the marker segments
    before it (EXIF thumbnails are skipped with their APP segment); None when there is none.
    """
    fh.seek(2)
    while True:
        marker = fh.read(2)
        while len(marker) == 2 and marker[0] == 0xFF and marker[1] == 0xFF:  # fill bytes
            marker = marker[1:] + fh.read(1)
        if len(marker) < 2 or marker[0] != 0xFF or marker[1] == 0xDA:  # corrupt, or scan data
            return None
        if marker[1] == 0x01 or 0xD0 <= marker[1] <= 0xD7:  # markers without a length
            continue
        head = fh.read(2)
        if len(head) < 2:
            return None
        length = int.from_bytes(head, "big")
        if marker[1] in _JPEG_SOF:
            sof = fh.read(5)
            if len(sof) < 5:
                return None
            return int.from_bytes(sof[3:5], "big"), int.from_bytes(sof[1:3], "big")
        fh.seek(max(length - 2, 0), 1)


def _image_size(path: Path) -> tuple[int, int] | None:
    """(width, height) of a PNG or JPEG from its header, without decoding; None otherwise."""
    with open(path, "rb") as fh:
        header = fh.read(24)
        if header.startswith(b"\x89PNG\r\n\x1a\n") and len(header) == 24:
            # Width and height sit at fixed offsets in the IHDR chunk, which comes first.
            return int.from_bytes(header[16:20], "big"), int.from_bytes(header[20:24], "big")
        if header.startswith(b"\xff\xd8"):
            return _jpeg_size(fh)
    return None


def _png_chunks_fit(data: np.ndarray) -> bool:
    """Whether every chunk of a PNG up to its (empty) IEND lies inside the file. OpenCV allocates
    a chunk's declared length before reading it: a 150-byte file could claim 3 GB.

    Args:
        data: the file's bytes (uint8), starting with the PNG signature.
    """
    pos, end = 8, data.size
    while pos + 8 <= end:
        length = int.from_bytes(data[pos:pos + 4].tobytes(), "big")
        if pos + 12 + length > end:
            return False
        if data[pos + 4:pos + 8].tobytes() == b"IEND":
            return length == 0  # OpenCV reads on past an IEND that claims data
        pos += 12 + length
    return False


def imread(path: str | Path, flags: int = cv2.IMREAD_UNCHANGED, what: str = "image") -> np.ndarray:
    """``cv2.imread`` that raises InputError instead of returning None.

    Reads through a byte buffer so that paths with spaces or non-ASCII characters work everywhere.
    Files over :data:`MAX_IMAGE_BYTES` are refused unread, and PNG or JPEG images of more than
    :data:`MAX_PIXELS` pixels before they are decoded (from their headers).
    """
    path = Path(path)
    _check_file(path, what)
    n_bytes = path.stat().st_size
    if n_bytes > MAX_IMAGE_BYTES:
        raise InputError(path, f"{what} file of {n_bytes} bytes is larger than the "
                         f"{MAX_IMAGE_BYTES} bytes allowed")
    try:
        size = _image_size(path)
        if size is not None and size[0] * size[1] > MAX_PIXELS:
            raise InputError(path, f"{size[0]}x{size[1]} image is larger than {MAX_PIXELS} pixels")
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as err:
        raise InputError(path, f"cannot read {what} ({err.strerror or err})") from None
    if data[:8].tobytes() == b"\x89PNG\r\n\x1a\n" and not _png_chunks_fit(data):
        raise InputError(path, f"not a readable {what} (truncated or corrupt PNG: a chunk "
                         "extends past the end of the file)")
    img = cv2.imdecode(data, flags)
    if img is None or img.size == 0:
        raise InputError(path, f"not a readable {what} (corrupt or unsupported format)")
    if img.shape[0] * img.shape[1] > MAX_PIXELS:  # formats whose header is not read above
        raise InputError(path, f"{img.shape[1]}x{img.shape[0]} image is larger than "
                         f"{MAX_PIXELS} pixels")
    return img


def load_npy(path: str | Path) -> np.ndarray:
    """A ``.npy`` array, memory-mapped: nothing is read until it is used, so its shape can be
    checked first; never unpickled.

    Raises:
        InputError: the file is not a readable ``.npy`` array.
    """
    try:
        with open(path, "rb") as fh:
            magic = fh.read(6)
    except OSError as err:
        raise InputError(path, f"cannot read ({err.strerror or err})") from None
    if magic != b"\x93NUMPY":
        raise InputError(path, "not a .npy array (no NUMPY header)")
    try:
        return np.load(path, allow_pickle=False, mmap_mode="r")
    except (ValueError, OSError, EOFError) as err:
        raise InputError(path, f"not a readable .npy array ({err})") from None
    except Exception:  # noqa: BLE001 - tokenize.TokenError, SyntaxError, ... from numpy's
        # parsing of a malformed header: bad input too, with a reason that reads as a tuple
        raise InputError(path, "not a readable .npy array (malformed header)") from None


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
        arr = load_npy(path)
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
