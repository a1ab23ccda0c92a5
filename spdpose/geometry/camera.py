"""Pinhole intrinsics: the camera model, the NOCS presets, back-projection and projection
(readers of intrinsics files: :mod:`spdpose.io.intrinsics`).

The camera frame is OpenCV's: x right, y down, z forward, metres.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from spdpose.errors import InputError

#: Focal lengths a real camera can have, as multiples of the image width: 0.1 is wider than a
#: 180-degree fisheye (about 0.32), 20 narrower than a 3-degree telephoto; a value outside is a
#: unit or typing mistake that back-projection would turn into points on a line or a plane.
FOCAL_RANGE = (0.1, 20.0)


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera intrinsics.

    Attributes:
        fx, fy: focal lengths, px.
        cx, cy: principal point, px (pixel centres at integer coordinates, as in OpenCV).
        width, height: image size the intrinsics belong to, px; None when unknown.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int | None = None
    height: int | None = None

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InputError(None, f"intrinsics {name} must be a number, got {value!r}")
            try:
                finite = math.isfinite(value)
            except OverflowError:  # an integer too large for a float
                raise InputError(None, f"intrinsics {name} is too large") from None
            if not finite:
                raise InputError(None, f"intrinsics {name} is not finite ({value})")
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(
                None, f"focal length must be positive (fx={self.fx:g}, fy={self.fy:g})"
            )
        for name in ("width", "height"):
            value = getattr(self, name)
            if value is not None and (
                isinstance(value, bool) or not isinstance(value, int) or value <= 0
            ):
                raise InputError(None, f"intrinsics {name} must be a positive integer, got {value!r}")

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K, float64."""
        return np.array(
            [[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]], dtype=np.float64
        )

    def to_dict(self) -> dict:
        """Plain dict for JSON documents (width/height omitted when unknown)."""
        return {k: v for k, v in asdict(self).items() if v is not None}

    def check_image(self, width: int, height: int, source: str | Path | None = None) -> None:
        """Raise InputError when these intrinsics cannot belong to a width x height image: a
        size other than their own, the principal point outside the image, or a focal length
        outside :data:`FOCAL_RANGE` times the width.

        Args:
            source: where they came from, for the message: a path, or an intrinsics source as
                :func:`resolve_intrinsics` gives it (``file:PATH``, ``preset:NAME``, ``options``).
        """
        source = _source_label(source)
        if self.width is not None and self.height is not None and (
            (self.width, self.height) != (width, height)
        ):
            raise InputError(
                source,
                f"intrinsics are for {self.width}x{self.height} images but the image is "
                f"{width}x{height}",
            )
        if not (0.0 <= self.cx <= width and 0.0 <= self.cy <= height):
            raise InputError(
                source,
                f"principal point ({self.cx:g}, {self.cy:g}) lies outside the "
                f"{width}x{height} image",
            )
        low, high = FOCAL_RANGE
        for name, value in (("fx", self.fx), ("fy", self.fy)):
            if not low * width <= value <= high * width:
                raise InputError(
                    source,
                    f"focal length {name}={value:g} px is outside {low:g}x..{high:g}x the image "
                    f"width ({low * width:g}..{high * width:g} px for {width}x{height}): no "
                    "real camera has it",
                )


def _source_label(source: str | Path | None) -> str | None:
    """An intrinsics source as a message names it: the file, the preset option or the options."""
    if source is None:
        return None
    text = str(source)
    if text.startswith("file:"):
        return text[len("file:"):]
    if text.startswith("preset:"):
        return f"--camera {text[len('preset:'):]}"
    return "--fx/--fy/--cx/--cy" if text == "options" else text


#: Camera presets of the NOCS datasets.
PRESETS: dict[str, Intrinsics] = {
    "real275": Intrinsics(591.0125, 590.16775, 322.525, 244.11084, 640, 480),
    "camera25": Intrinsics(577.5, 577.5, 319.5, 239.5, 640, 480),
}


def preset(name: str) -> Intrinsics:
    """Intrinsics of a named preset (``real275`` or ``camera25``)."""
    key = name.lower()
    if key not in PRESETS:
        raise InputError("--camera", f"unknown camera {name!r} (known: {', '.join(PRESETS)})")
    return PRESETS[key]


def backproject(depth_m: np.ndarray, intrinsics: Intrinsics, rows: np.ndarray,
                cols: np.ndarray) -> np.ndarray:
    """Back-project pixels to camera-frame points.

    Args:
        depth_m: (H, W) float, metres.
        intrinsics: the camera.
        rows, cols: (N,) int pixel coordinates.

    Returns:
        (N, 3) float32 points, metres: z = depth, x = (u - cx) z / fx, y = (v - cy) z / fy.
    """
    z = depth_m[rows, cols].astype(np.float64)
    x = (cols - intrinsics.cx) * z / intrinsics.fx
    y = (rows - intrinsics.cy) * z / intrinsics.fy
    return np.stack([x, y, z], axis=1).astype(np.float32)


def project(points: np.ndarray, intrinsics: Intrinsics) -> np.ndarray:
    """Project camera-frame points to pixels.

    Args:
        points: (N, 3) metres, z > 0.

    Returns:
        (N, 2) float64 pixel coordinates (u, v).
    """
    p = np.asarray(points, dtype=np.float64)
    z = np.where(np.abs(p[:, 2]) < 1e-9, 1e-9, p[:, 2])
    return np.stack(
        [intrinsics.fx * p[:, 0] / z + intrinsics.cx, intrinsics.fy * p[:, 1] / z + intrinsics.cy],
        axis=1,
    )
