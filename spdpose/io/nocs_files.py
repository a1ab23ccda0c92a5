"""The NOCS dataset's per-frame files: instance masks, ``_meta.txt`` and NOCS coordinate maps.

Conventions (docs/reference.md, "File formats"): a mask is read as a 3-channel image whose third channel in
OpenCV order (red) holds the instance id, with 0 and 255 as background; a coordinate map stores
NOCS coordinate + 0.5 as RGB/255 with z flipped (z = 1 - blue/255).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.errors import InputError
from spdpose.io.images import imread

#: Mask values that mean "no instance".
BACKGROUND_IDS = (0, 255)


@dataclass(frozen=True)
class MetaEntry:
    """One line of a NOCS ``_meta.txt``.

    Attributes:
        instance_id: id of the instance in the mask.
        class_id: NOCS class id (0 = background object, 1..6 = CATEGORIES).
        model_id: the object model's name.
        synset: the ShapeNet synset (CAMERA frames), or None (REAL frames).
    """

    instance_id: int
    class_id: int
    model_id: str
    synset: str | None = None


def read_instance_mask(path: str | Path) -> np.ndarray:
    """Read an instance-id mask.

    Returns:
        (H, W) int32 ids as stored (background stays 0 or 255); :func:`instance_ids` lists the
        instances.
    """
    img = imread(path, cv2.IMREAD_UNCHANGED, "mask")
    if img.ndim == 3:
        if img.shape[2] < 3:
            raise InputError(path, f"mask has {img.shape[2]} channels; expected 1, 3 or 4")
        img = img[:, :, 2]
    if img.dtype not in (np.uint8, np.uint16):
        raise InputError(path, f"mask must hold 8- or 16-bit integers, got {img.dtype}")
    return img.astype(np.int32)


def instance_ids(mask: np.ndarray) -> list[int]:
    """Sorted instance ids present in a mask, background values excluded."""
    ids = np.unique(mask)
    return [int(i) for i in ids if int(i) not in BACKGROUND_IDS]


def read_meta(path: str | Path) -> list[MetaEntry]:
    """Parse a NOCS ``_meta.txt`` (``instance_id class_id [synset] model_id`` per line)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "meta file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(path, f"cannot read meta file ({err})") from None
    entries: list[MetaEntry] = []
    seen: set[int] = set()
    for lineno, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) not in (3, 4):
            raise InputError(
                path, f"line {lineno}: expected 'instance_id class_id [synset] model_id', "
                f"got {len(fields)} fields"
            )
        try:
            inst, cls = int(fields[0]), int(fields[1])
        except ValueError:
            raise InputError(path, f"line {lineno}: instance and class ids must be integers") from None
        if not 0 <= cls <= len(CATEGORIES):
            raise InputError(path, f"line {lineno}: class id {cls} is not one of 0..{len(CATEGORIES)}")
        if inst in seen:
            raise InputError(path, f"line {lineno}: instance id {inst} appears twice")
        seen.add(inst)
        synset = fields[2] if len(fields) == 4 else None
        entries.append(MetaEntry(inst, cls, fields[-1], synset))
    if not entries:
        raise InputError(path, "meta file lists no instances")
    return entries


def write_meta(path: str | Path, entries: list[MetaEntry]) -> None:
    """Write a NOCS ``_meta.txt``."""
    lines = []
    for e in entries:
        mid = f"{e.synset} {e.model_id}" if e.synset else e.model_id
        lines.append(f"{e.instance_id} {e.class_id} {mid}")
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def decode_nocs_map(image_bgr: np.ndarray) -> np.ndarray:
    """Decode a coordinate map as OpenCV reads it.

    Args:
        image_bgr: (H, W, 3) uint8, BGR order.

    Returns:
        (H, W, 3) float64 NOCS coordinates in [-0.5, 0.5] (canonical frame, x y z).
    """
    rgb = image_bgr[:, :, ::-1].astype(np.float64) / 255.0
    rgb[:, :, 2] = 1.0 - rgb[:, :, 2]
    return rgb - 0.5


def encode_nocs_map(coords: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Encode NOCS coordinates as the dataset's coordinate-map image.

    Args:
        coords: (H, W, 3) NOCS coordinates in [-0.5, 0.5].
        valid: (H, W) bool; pixels outside are written black. None: all valid.

    Returns:
        (H, W, 3) uint8 in BGR order, ready for ``cv2.imwrite``.
    """
    c = np.clip(np.asarray(coords, np.float64) + 0.5, 0.0, 1.0)
    c[..., 2] = 1.0 - c[..., 2]
    img = np.round(c * 255.0).astype(np.uint8)[:, :, ::-1]
    if valid is not None:
        img = np.where(valid[..., None], img, 0).astype(np.uint8)
    return np.ascontiguousarray(img)


def read_nocs_map(path: str | Path) -> np.ndarray:
    """Read a NOCS coordinate PNG; returns (H, W, 3) float64 NOCS coordinates."""
    img = imread(path, cv2.IMREAD_UNCHANGED, "NOCS map")
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise InputError(path, "NOCS map must be a 3-channel colour image")
    if img.dtype != np.uint8:
        raise InputError(path, f"NOCS map must be 8-bit, got {img.dtype}")
    return decode_nocs_map(img[:, :, :3])


def companion_file(rgb: str | Path, suffix: str) -> Path | None:
    """NOCS-style companion file of a colour image (``0000_color.png`` -> ``0000_mask.png``)."""
    rgb = Path(rgb)
    name = rgb.name
    for tag in ("_color", "_rgb"):
        if tag in name:
            candidate = rgb.with_name(name[: name.rindex(tag)] + suffix)
            return candidate if candidate.is_file() else None
    return None
