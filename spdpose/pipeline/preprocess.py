"""Pre-processing of one detected instance for DeformNet, as in the SPD reference evaluation.

The rules (docs/reference.md, "Pre-processing"): a square crop window around the detection box,
the valid pixels (mask and depth > 0) inside it, a fixed-size sample ``choose`` of them, their
camera-frame points, the colour crop resized and normalised, and ``choose`` re-mapped into the
resized crop.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from spdpose.geometry.camera import Intrinsics, backproject

#: ImageNet normalisation of the colour crop (RGB order).
IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)

#: Instances with fewer valid pixels than this are not sent to the network.
MIN_POINTS = 32


@dataclass(frozen=True)
class Window:
    """A crop window, rows [rmin, rmax) and columns [cmin, cmax), px."""

    rmin: int
    rmax: int
    cmin: int
    cmax: int

    @property
    def size(self) -> int:
        """Side length, px (the window is square)."""
        return self.rmax - self.rmin


@dataclass
class InstanceInput:
    """Network inputs of one instance.

    Attributes:
        points: (n_pts, 3) float32, camera-frame metres of the sampled pixels.
        rgb: (3, crop, crop) float32, normalised colour crop (RGB).
        choose: (n_pts,) int64, sampled pixels as flat indices into the crop x crop image.
        window: the crop window in the image.
        n_valid: number of valid pixels in the window before sampling.
    """

    points: np.ndarray
    rgb: np.ndarray
    choose: np.ndarray
    window: Window
    n_valid: int


def mask_bbox(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """Tight box of a mask: (y1, x1, y2, x2) with y1, x1 the first rows/columns and y2, x2 the
    last + 1, px. None for an empty mask.
    """
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(mask.any(axis=0))
    return int(rows[0]), int(cols[0]), int(rows[-1]) + 1, int(cols[-1]) + 1


def crop_window(
    bbox: tuple[int, int, int, int], height: int, width: int, *, step: int = 40,
    max_size: int = 440,
) -> Window:
    """The reference's square crop window, generalised to any image size.

    The side is ``(max(y2 - y1, x2 - x1) // step + 1) * step``, capped at ``max_size``, centred
    on the box centre (integer division) and shifted back inside the image. For 640x480 images
    this is exactly the reference rule. Images smaller than the window also cap it at their
    shorter side (rounded down to even), so that the window always fits.

    Args:
        bbox: (y1, x1, y2, x2), px.
        height, width: image size, px.
    """
    y1, x1, y2, x2 = (int(v) for v in bbox)
    size = (max(y2 - y1, x2 - x1) // step + 1) * step
    size = min(size, max_size, height - height % 2, width - width % 2)
    half = size // 2
    cy, cx = (y1 + y2) // 2, (x1 + x2) // 2
    rmin, rmax, cmin, cmax = cy - half, cy + half, cx - half, cx + half
    if rmin < 0:
        rmax, rmin = rmax - rmin, 0
    if cmin < 0:
        cmax, cmin = cmax - cmin, 0
    if rmax > height:
        rmin, rmax = rmin - (rmax - height), height
    if cmax > width:
        cmin, cmax = cmin - (cmax - width), width
    return Window(rmin, rmax, cmin, cmax)


def valid_indices(mask: np.ndarray, depth_m: np.ndarray, window: Window) -> np.ndarray:
    """Flat indices (row-major, within the window) of pixels in the mask with depth > 0.

    Returns:
        (K,) int64, increasing.
    """
    sl = (slice(window.rmin, window.rmax), slice(window.cmin, window.cmax))
    valid = np.logical_and(mask[sl], depth_m[sl] > 0)
    return np.flatnonzero(valid).astype(np.int64)


def sample_choose(choose: np.ndarray, n_pts: int, rng: np.random.Generator | None
                  ) -> np.ndarray:
    """Exactly ``n_pts`` of the valid indices: a random subset in raster order when there are
    more (with ``rng`` None, evenly spaced instead: positions ``floor(i K / n_pts)``, the
    instance classifier's deterministic rule), the indices repeated by wrapping around (numpy
    'wrap' padding) when there are fewer.

    Args:
        choose: (K,) int64, K >= 1.

    Returns:
        (n_pts,) int64.
    """
    k = choose.shape[0]
    if k > n_pts:
        if rng is None:
            return choose[(np.arange(n_pts) * k) // n_pts]
        keep = np.sort(rng.choice(k, size=n_pts, replace=False))
        return choose[keep]
    return np.pad(choose, (0, n_pts - k), mode="wrap")


def colour_crop(rgb: np.ndarray, window: Window, crop_size: int) -> np.ndarray:
    """The window of the colour image, resized to crop_size x crop_size (bilinear), scaled to
    [0, 1] and normalised with the ImageNet mean and std.

    Args:
        rgb: (H, W, 3) uint8, RGB.

    Returns:
        (3, crop_size, crop_size) float32.
    """
    patch = rgb[window.rmin:window.rmax, window.cmin:window.cmax]
    return normalise_crop(cv2.resize(patch, (crop_size, crop_size),
                                     interpolation=cv2.INTER_LINEAR))


def normalise_crop(patch: np.ndarray) -> np.ndarray:
    """A resized colour crop (S, S, 3) uint8 RGB scaled to [0, 1] and normalised with the
    ImageNet mean and std, channels first: (3, S, S) float32.
    """
    x = patch.astype(np.float32) / np.float32(255.0)
    x = (x - IMAGENET_MEAN) / IMAGENET_STD
    return np.ascontiguousarray(x.transpose(2, 0, 1))


def remap_choose(choose: np.ndarray, window_size: int, crop_size: int) -> np.ndarray:
    """Re-map flat window indices into the resized crop.

    ``row = idx // window``, ``col = idx % window``, ``ratio = crop / window``, new index
    ``floor(row * ratio) * crop + floor(col * ratio)``.
    """
    ratio = crop_size / window_size
    rows = choose // window_size
    cols = choose % window_size
    return (np.floor(rows * ratio) * crop_size + np.floor(cols * ratio)).astype(np.int64)


def first_occurrences(values: np.ndarray) -> np.ndarray:
    """Index of the first occurrence of each distinct value, in increasing order of the value.

    ``np.unique(values, return_index=True)[1]`` (the same stable sort) without its wrapper,
    which costs more than the sort for the 1024 crop indices of one instance.

    Args:
        values: (N,) integers, e.g. the crop indices of the sampled points.

    Returns:
        (M,) int64 indices into ``values``, M the number of distinct values.
    """
    order = np.argsort(values, kind="stable")
    ordered = values[order]
    starts = np.empty(len(values), bool)
    starts[:1] = True
    np.not_equal(ordered[1:], ordered[:-1], out=starts[1:])
    return order[starts]


def window_points(choose: np.ndarray, window: Window, depth_m: np.ndarray,
                  intrinsics: Intrinsics) -> np.ndarray:
    """Camera-frame points (n, 3) float32, metres, of flat window indices."""
    w = window.cmax - window.cmin
    rows = window.rmin + choose // w
    cols = window.cmin + choose % w
    return backproject(depth_m, intrinsics, rows, cols)


def prepare_instance(
    rgb: np.ndarray,
    depth_m: np.ndarray,
    mask: np.ndarray,
    bbox: tuple[int, int, int, int],
    intrinsics: Intrinsics,
    rng: np.random.Generator | None,
    *,
    n_pts: int = 1024,
    crop_size: int = 192,
    max_window: int = 440,
) -> tuple[InstanceInput | None, int]:
    """All network inputs of one instance and its number of valid pixels in the window; the
    inputs are None when there are fewer than MIN_POINTS valid pixels (the reference keeps such
    instances with an identity pose).

    Args:
        rgb: (H, W, 3) uint8 RGB.
        depth_m: (H, W) float, metres (0 = no depth).
        mask: (H, W) bool instance mask.
        bbox: (y1, x1, y2, x2) detection box, px.
        rng: the point sampling's (:func:`sample_choose`; None: evenly spaced).
    """
    h, w = depth_m.shape
    window = crop_window(bbox, h, w, max_size=max_window)
    choose = valid_indices(mask, depth_m, window)
    if choose.shape[0] < MIN_POINTS:
        return None, int(choose.shape[0])
    sampled = sample_choose(choose, n_pts, rng)
    points = window_points(sampled, window, depth_m, intrinsics)
    inst = InstanceInput(
        points=points,
        rgb=colour_crop(rgb, window, crop_size),
        choose=remap_choose(sampled, window.size, crop_size),
        window=window,
        n_valid=int(choose.shape[0]),
    )
    return inst, inst.n_valid
