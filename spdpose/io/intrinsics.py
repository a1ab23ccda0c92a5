"""Camera intrinsics from files and options: the readers of the common formats and the
documented precedence of the sources.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from spdpose.errors import InputError
from spdpose.geometry.camera import Intrinsics, preset
from spdpose.io.images import load_npy


def _from_matrix(values: object, source: Path, width=None, height=None) -> Intrinsics:
    try:
        k = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise InputError(source, "camera matrix holds non-numeric values or is not a 3x3 "
                         "matrix of numbers") from None
    if k.shape == (9,):
        k = k.reshape(3, 3)
    if k.shape != (3, 3):
        raise InputError(source, f"camera matrix must be 3x3, got shape {k.shape}")
    if not np.all(np.isfinite(k)):
        raise InputError(source, "camera matrix holds NaN or infinite values")
    if not np.allclose(k[2], [0.0, 0.0, 1.0]) or k[1, 0] != 0.0:
        raise InputError(
            source, "not a pinhole camera matrix (expected [[fx,0,cx],[0,fy,cy],[0,0,1]])"
        )
    if abs(k[0, 1]) > 1e-9:
        raise InputError(source, f"camera matrix has skew {k[0, 1]:g}; only zero skew is supported")
    try:
        return Intrinsics(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]),
                          width, height)
    except InputError as err:
        raise InputError(source, err.problem) from None


def _int_or_none(doc: dict, key: str, source: Path) -> int | None:
    value = doc.get(key)
    if value is None:
        return None
    if isinstance(value, float) and value.is_integer():
        value = int(value)
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise InputError(source, f"{key} must be a positive integer, got {value!r}")
    return value


def load_intrinsics(path: str | Path) -> Intrinsics:
    """Read intrinsics from a file.

    Accepted: a JSON object ``{fx, fy, cx, cy[, width, height]}``; an Open3D
    PinholeCameraIntrinsic JSON (``intrinsic_matrix``, 9 numbers in column-major order, with
    ``width``/``height``); a JSON object with a 3x3 ``K`` or ``camera_matrix``; a JSON 3x3 list;
    a text file of 9 numbers (row-major 3x3); or a ``.npy`` 3x3 array (never unpickled).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "intrinsics file not found")
    if path.suffix.lower() == ".npy":

        arr = load_npy(path)
        if arr.size > 9:  # before anything of it is read
            raise InputError(path, f"camera matrix must be 3x3, got shape {arr.shape}")
        return _from_matrix(np.array(arr), path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(path, f"cannot read intrinsics ({err})") from None
    if not text.strip():
        raise InputError(path, "intrinsics file is empty")
    try:
        doc = json.loads(text)
    except RecursionError:
        raise InputError(path, "not valid JSON (nested too deeply)") from None
    except json.JSONDecodeError:
        try:
            numbers = [float(tok) for tok in text.replace(",", " ").split()]
        except ValueError:
            raise InputError(
                path, "neither JSON nor a whitespace-separated 3x3 matrix"
            ) from None
        return _from_matrix(numbers, path)
    if isinstance(doc, list):
        return _from_matrix(doc, path)
    if not isinstance(doc, dict):
        raise InputError(path, "intrinsics JSON must be an object or a 3x3 list")
    width, height = _int_or_none(doc, "width", path), _int_or_none(doc, "height", path)
    if "intrinsic_matrix" in doc:  # Open3D stores K column-major
        try:
            k = np.asarray(doc["intrinsic_matrix"], dtype=np.float64)
        except (TypeError, ValueError, OverflowError):
            raise InputError(path, "intrinsic_matrix holds non-numeric values") from None
        if k.shape != (9,):
            raise InputError(path, f"intrinsic_matrix must hold 9 numbers, got shape {k.shape}")
        return _from_matrix(k.reshape(3, 3).T, path, width, height)
    for key in ("K", "camera_matrix"):
        if key in doc:
            return _from_matrix(doc[key], path, width, height)
    missing = [k for k in ("fx", "fy", "cx", "cy") if k not in doc]
    if missing:
        raise InputError(
            path,
            f"missing {', '.join(missing)} (expected {{fx, fy, cx, cy}}, an Open3D "
            "intrinsic_matrix, or a 3x3 K)",
        )
    try:
        return Intrinsics(doc["fx"], doc["fy"], doc["cx"], doc["cy"], width, height)
    except InputError as err:
        raise InputError(path, err.problem) from None


def find_intrinsics_beside(image_path: str | Path) -> Path | None:
    """The intrinsics file that travels with an image: ``intrinsics.json`` in its folder, else
    a single Open3D-style ``camera*.json`` there (or in the parent, for ``color/`` layouts).
    """
    folder = Path(image_path).resolve().parent
    for candidate_dir in (folder, folder.parent):
        plain = candidate_dir / "intrinsics.json"
        if plain.is_file():
            return plain
        cams = sorted(candidate_dir.glob("camera*.json"))
        if len(cams) == 1:
            return cams[0]
    return None


INTRINSICS_HELP = (
    "give the camera with --intrinsics FILE (JSON {fx, fy, cx, cy}, Open3D camera JSON or a 3x3 "
    "matrix), --camera real275|camera25, or --fx/--fy/--cx/--cy, or put an intrinsics.json "
    "beside the colour image"
)


def resolve_intrinsics(rgb: Path, intrinsics_file: Path | None, camera: str | None,
                       fx: float | None, fy: float | None, cx: float | None,
                       cy: float | None) -> tuple[Intrinsics, str]:
    """The frame's intrinsics and where they came from, by the documented precedence: an
    explicit option, else a file beside the colour image; never a silent default.
    """
    given = [n for n, v in (("--intrinsics", intrinsics_file), ("--camera", camera)) if v]
    numbers = {"fx": fx, "fy": fy, "cx": cx, "cy": cy}
    if any(v is not None for v in numbers.values()):
        given.append("--fx/--fy/--cx/--cy")
    if len(given) > 1:
        raise InputError(None, f"give the intrinsics once, not with {' and '.join(given)}")
    if intrinsics_file is not None:
        return load_intrinsics(intrinsics_file), f"file:{intrinsics_file}"
    if camera is not None:
        return preset(camera), f"preset:{camera.lower()}"
    if given:
        missing = [f"--{k}" for k, v in numbers.items() if v is None]
        if missing:
            raise InputError(None, f"missing {', '.join(missing)} (all four of --fx/--fy/--cx/--cy)")
        try:
            return Intrinsics(fx, fy, cx, cy), "options"
        except InputError as err:
            raise InputError("--fx/--fy/--cx/--cy", err.problem) from None
    beside = find_intrinsics_beside(rgb)
    if beside is not None:
        return load_intrinsics(beside), f"file:{beside}"
    raise InputError(rgb, f"no camera intrinsics: {INTRINSICS_HELP}")
