"""Training samples for DeformNet, cut once from ``spdpose synth`` scenes and kept in memory.

Training on two CPU cores cannot afford decoding PNGs in the loop, so every labelled instance of
a scene folder is pre-processed once, with the inference rules of :mod:`spdpose.pipeline.preprocess`
(square window, valid pixels, colour crop, ``choose`` re-mapped into the crop), into fixed-size
arrays saved as ``.npy`` files in a cache folder. The training loop then only samples pixels,
jitters and stacks.

The symmetry Map operator of the paper (section 3.3) is applied here: for categories symmetric
about y (bottle, bowl, can, and mugs whose handle is hidden) the ground-truth rotation is
replaced by the one of the same symmetry class with no yaw about y relative to the camera, and
the NOCS targets are rotated with it, so that the correspondence loss has one answer.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from spdpose.categories import CATEGORIES, SYMMETRIC
from spdpose.errors import InputError
from spdpose.geometry.camera import Intrinsics, backproject
from spdpose.io.images import read_depth, read_rgb
from spdpose.io.nocs_files import read_instance_mask, read_nocs_map
from spdpose.pipeline.preprocess import MIN_POINTS, crop_window, mask_bbox, remap_choose, valid_indices
from spdpose.runtime.processes import pool_context

#: Version of the cache layout; a cache of another version is rebuilt.
CACHE_VERSION = 1
#: Fields of the cache, each saved as ``<name>.npy``.
FIELDS = ("crops", "points", "nocs", "choose", "counts", "models", "cat_ids", "symmetric")


@dataclass
class InstanceSet:
    """Pre-processed training instances (N of them).

    Attributes:
        crops: (N, S, S, 3) uint8 RGB colour crops (S = crop size, px).
        points: (N, K, 3) float32 camera-frame metres of up to K valid pixels (padded by repeat).
        nocs: (N, K, 3) float32 NOCS coordinates of the same pixels (Map operator applied).
        choose: (N, K) int32 flat indices of those pixels in the S x S crop.
        counts: (N,) int32 how many of the K entries are distinct valid pixels.
        models: (N, P, 3) float32 surface points of each instance's model, NOCS units.
        cat_ids: (N,) int64 category index (class id - 1).
        symmetric: (N,) bool, whether the Map operator was applied.
    """

    crops: np.ndarray
    points: np.ndarray
    nocs: np.ndarray
    choose: np.ndarray
    counts: np.ndarray
    models: np.ndarray
    cat_ids: np.ndarray
    symmetric: np.ndarray

    def __len__(self) -> int:
        return int(self.cat_ids.shape[0])


def symmetry_map(rotation: np.ndarray) -> np.ndarray:
    """The Map operator's rotation about the NOCS y axis for a y-symmetric object.

    Returns S (3, 3) such that ``rotation @ S`` has its x axis in the plane of the camera's x and
    z components as the reference canonicalisation (``R[0,0] + R[2,2]``, ``R[0,2] - R[2,0]``);
    NOCS targets become ``nocs @ S`` (row vectors), leaving ``R @ nocs`` unchanged.

    Args:
        rotation: (3, 3) NOCS -> camera rotation.
    """
    cx = rotation[0, 0] + rotation[2, 2]
    sy = rotation[0, 2] - rotation[2, 0]
    norm = float(np.hypot(cx, sy))
    if norm < 1e-9:  # pragma: no cover - the axis lies exactly along the camera's y axis
        return np.eye(3)
    c, s = cx / norm, sy / norm
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def cut_instance(rgb: np.ndarray, depth_m: np.ndarray, intrinsics: Intrinsics,
                 mask: np.ndarray, *, crop_size: int, max_points: int,
                 rng: np.random.Generator) -> dict | None:
    """One instance cut with the inference window and crop rules.

    Args:
        rgb: (H, W, 3) uint8; depth_m: (H, W) metres; mask: (H, W) bool.
        max_points: valid pixels kept (a random subset from ``rng`` when there are more; the
            entries past ``counts`` repeat the first ones).

    Returns:
        ``crops`` (S, S, 3) uint8, ``points`` (K, 3) float32 m, ``choose`` (K,) int32 crop
        indices, ``counts``, and the pixels' ``rows`` and ``cols`` (K,) in the frame; None
        with fewer than MIN_POINTS valid pixels.
    """
    bbox = mask_bbox(mask)
    if bbox is None:
        return None
    h, w = depth_m.shape
    window = crop_window(bbox, h, w)
    choose = valid_indices(mask, depth_m, window)
    if choose.shape[0] < MIN_POINTS:
        return None
    if choose.shape[0] > max_points:
        choose = np.sort(rng.choice(choose, size=max_points, replace=False))
    count = choose.shape[0]
    choose = np.pad(choose, (0, max_points - count), mode="wrap")
    rows = window.rmin + choose // window.size
    cols = window.cmin + choose % window.size
    patch = rgb[window.rmin:window.rmax, window.cmin:window.cmax]
    return {"crops": cv2.resize(patch, (crop_size, crop_size), interpolation=cv2.INTER_LINEAR),
            "points": backproject(depth_m, intrinsics, rows, cols).astype(np.float32),
            "choose": remap_choose(choose, window.size, crop_size).astype(np.int32),
            "counts": np.int32(count), "rows": rows, "cols": cols}


def read_labelled_frame(folder: Path, stem: str, label: dict
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, Intrinsics]:
    """A scene frame's colour (H, W, 3) uint8, depth (H, W) metres, instance mask (H, W) and
    camera (from its ``label``).

    Raises:
        InputError: an image cannot be read.
    """
    rgb = read_rgb(folder / f"{stem}_color.png")
    depth = read_depth(folder / f"{stem}_depth.png").metres
    mask = read_instance_mask(folder / f"{stem}_mask.png")
    cam = label["intrinsics"]
    return rgb, depth, mask, Intrinsics(fx=float(cam["fx"]), fy=float(cam["fy"]),
                                        cx=float(cam["cx"]), cy=float(cam["cy"]))


def _frame_instances(args) -> tuple[list[dict], str | None]:
    """Cut every labelled instance of one frame (runs in a worker process).

    Returns:
        The instances, and None; or, for a frame whose images cannot be used, None and the
        reason (a synthetic frame can have no valid depth pixel when the camera is
        nearer to everything than the sensor model's range).
    """
    folder, stem, crop_size, max_points, seed = args
    folder = Path(folder)
    label = json.loads((folder / f"{stem}_label.json").read_text(encoding="utf-8"))
    points_file = folder / f"{stem}_points.npy"
    if not points_file.is_file():
        raise InputError(points_file, "missing: make the scenes with spdpose synth "
                         "--model-points 1024")
    model_points = np.load(points_file, allow_pickle=False)
    try:
        rgb, depth, mask, intrinsics = read_labelled_frame(folder, stem, label)
        coords = read_nocs_map(folder / f"{stem}_coord.png")
    except InputError as err:
        return None, str(err)
    rng = np.random.default_rng([seed, int(label["frame"])])
    out = []
    for k, inst in enumerate(label["instances"]):
        cut = cut_instance(rgb, depth, intrinsics, mask == int(inst["instance_id"]),
                           crop_size=crop_size, max_points=max_points, rng=rng)
        if cut is None:
            continue
        rows, cols = cut.pop("rows"), cut.pop("cols")
        nocs = coords[rows, cols]
        cat = str(inst["category"])
        sym = cat in SYMMETRIC or (cat == "mug" and int(inst["handle_visibility"]) == 0)
        if sym:
            nocs = nocs @ symmetry_map(np.asarray(inst["rotation"], np.float64))
        out.append({**cut, "nocs": nocs.astype(np.float32),
                    "models": model_points[k].astype(np.float32),
                    "cat_ids": np.int64(CATEGORIES.index(cat)), "symmetric": np.bool_(sym)})
    return out, None


def map_frames(work, jobs: list, *, workers: int, log=None, progress=None) -> tuple[list, int]:
    """``work`` over the frames' jobs in worker processes, in job order, skipping the frames it
    cannot use (the training caches of the DeformNet and of the segmenter).

    Args:
        work: picklable ``work(job) -> (result, problem)``; ``problem`` is None, or the reason
            the frame is left out (logged as ``skipped a frame: <problem>``).
        progress: ``progress(frames_done, results) -> str``, the log line every 500 frames.

    Returns:
        The results of the usable frames, in job order, and how many frames were skipped.
    """
    results: list = []
    skipped = 0
    with ProcessPoolExecutor(max_workers=max(1, workers), mp_context=pool_context()) as pool:
        for n, (result, problem) in enumerate(pool.map(work, jobs, chunksize=8)):
            if problem is None:
                results.append(result)
            else:
                skipped += 1
                if log is not None:
                    log(f"skipped a frame: {problem}")
            if log is not None and progress is not None and (n + 1) % 500 == 0:
                log(progress(n + 1, results))
    return results, skipped


def save_cache(cache: Path, arrays: dict[str, np.ndarray], index: dict) -> None:
    """Write a training cache: each array as ``<name>.npy`` (written beside, then renamed), and
    ``cache.json`` (``index``: its key and counts) last, so that an interrupted write is never
    taken for a cache.
    """
    cache.mkdir(parents=True, exist_ok=True)
    for name, array in arrays.items():
        tmp = cache / f".{name}.npy.part"
        with open(tmp, "wb") as fh:
            np.save(fh, array, allow_pickle=False)
        os.replace(tmp, cache / f"{name}.npy")
    (cache / "cache.json").write_text(json.dumps(index) + "\n", encoding="utf-8")


def open_cache(cache: Path, key: dict, names: tuple[str, ...], log=None) -> dict | None:
    """The arrays of a training cache made with ``key``, or None when it must be cut (again).

    A cache made for other frames or settings is cut again in place; ``log`` is told why, with
    the key fields that differ, since a wrong folder list replaces a cache that took minutes.
    """
    index = cache / "cache.json"
    if not index.is_file():
        return None
    old = json.loads(index.read_text(encoding="utf-8")).get("key")
    if old == key:
        return {n: np.load(cache / f"{n}.npy", allow_pickle=False) for n in names}
    if log is not None:
        log(f"{cache}: the cache there was cut {describe_key_change(old, key)}; "
            "cutting it again, which replaces it")
    return None


def describe_key_change(old: object, new: dict) -> str:
    """How an old cache key differs from ``new``, in words (``frames`` summarised by counts)."""
    if not isinstance(old, dict):
        return "by an unknown version"
    parts = []
    for name, value in new.items():
        before = old.get(name)
        if before == value:
            continue
        if name == "frames" and isinstance(before, list):
            kept = len(set(before) & set(value))
            parts.append(f"from other frames ({len(before)} frames, {kept} of them among the "
                         f"{len(value)} asked for now)")
        else:
            parts.append(f"with {name} {before!r} (now {value!r})")
    return ", ".join(parts) or "with other settings"


def scene_stems(folder: Path) -> list[str]:
    """Frame prefixes (``0000``, ...) of a scene folder that have a label."""
    return sorted(p.name[: -len("_label.json")] for p in folder.glob("*_label.json"))


def cached_cut(folders: list[Path], cache: Path, key: dict, fields: tuple[str, ...], work,
               job: tuple, *, workers: int = 1, log=None, verb: str = "cut",
               nothing: str = "no instance with enough valid pixels", index=None
               ) -> dict[str, np.ndarray]:
    """A training cache of scene folders' frames: loaded when ``cache`` was cut with the same
    ``key`` and frames, else cut again by ``work`` in worker processes (:func:`map_frames`).

    Args:
        key: what the cut depends on besides the frames (saved as the cache's key with them).
        fields: the arrays each instance ``work`` returns has, stacked and saved.
        work: picklable ``work((folder, stem, *job)) -> (instances, problem)``.
        verb: the progress line's, ``<verb> N/M frames, K instances``.
        nothing: the error when no frame gives an instance.
        index: ``index(arrays) -> dict``, more counts for ``cache.json``.

    Returns:
        The arrays by field name.
    """
    stems = [(f, s) for f in folders for s in scene_stems(f)]
    if not stems:
        raise InputError(folders[0] if folders else None, "no labelled frames (*_label.json)")
    key = {**key, "frames": [f"{f.resolve()}/{s}" for f, s in stems]}
    cached = open_cache(cache, key, fields, log)
    if cached is not None:
        return cached
    jobs = [(str(f), s, *job) for f, s in stems]
    per_frame, skipped = map_frames(
        work, jobs, workers=workers, log=log,
        progress=lambda n, done: f"{verb} {n}/{len(jobs)} frames, {sum(map(len, done))} instances")
    items = [it for frame_items in per_frame for it in frame_items]
    if not items:
        raise InputError(folders[0], nothing)
    arrays = {k: np.stack([it[k] for it in items]) for k in fields}
    save_cache(cache, arrays, {"key": key, "instances": len(items),
                               **(index(arrays) if index is not None else {}),
                               "skipped_frames": skipped})
    return arrays


def build_instances(folders: list[Path], cache: Path, *, crop_size: int, max_points: int = 2048,
                    seed: int = 0, workers: int = 1, log=None) -> InstanceSet:
    """Cut the instances of scene folders into ``cache`` (or load it when it matches).

    Args:
        folders: ``spdpose synth`` outputs made with ``--model-points``.
        cache: folder for the ``.npy`` fields and ``cache.json``.
        crop_size: side of the colour crops, px.
        max_points: valid pixels kept per instance (a random subset when there are more).
    """
    key = {"version": CACHE_VERSION, "crop_size": crop_size, "max_points": max_points,
           "seed": seed}
    return InstanceSet(**cached_cut(folders, cache, key, FIELDS, _frame_instances,
                                    (crop_size, max_points, seed), workers=workers, log=log))
