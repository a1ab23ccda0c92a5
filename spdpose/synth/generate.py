"""Scene generation end to end: sample, render, add sensor noise, write, in parallel if asked.

Frame ``i`` of a run with seed ``S`` draws everything from ``np.random.default_rng([S, i])``, so
its files do not depend on the number of workers or on which frames were generated before.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from spdpose.categories import CATEGORIES, class_id
from spdpose.geometry.camera import Intrinsics, preset
from spdpose.io.nocs_files import MetaEntry, encode_nocs_map
from spdpose.runtime.processes import pool_context
from spdpose.synth.mesh import sample_surface
from spdpose.synth.render import Renderer
from spdpose.synth.scene import Scene, SceneConfig, sample_scene
from spdpose.synth.sensor import SensorModel
from spdpose.synth.writer import (
    GENERATOR_VERSION,
    LABEL_FORMAT,
    write_frame_files,
    write_intrinsics,
)


@dataclass(frozen=True)
class GeneratorConfig:
    """Everything that determines a generated set.

    Attributes:
        intrinsics: the camera.
        width, height: image size, px.
        seed: the run's seed.
        sensor: the depth/colour sensor model, or None for exact depth and clean colour.
        scene: scene sampling parameters.
        png_level: zlib level of the PNGs (0..9; 1 is fast, 9 small).
        min_visible_pixels: objects with fewer visible pixels stay unlabelled clutter.
        handle_min_pixels: a mug's handle counts as visible from this many pixels.
        model_points: points per instance to write into ``NNNN_points.npy`` (0: none).
    """

    intrinsics: Intrinsics
    width: int = 640
    height: int = 480
    seed: int = 0
    sensor: SensorModel | None = field(default_factory=SensorModel)
    scene: SceneConfig = field(default_factory=SceneConfig)
    png_level: int = 1
    min_visible_pixels: int = 50
    handle_min_pixels: int = 10
    model_points: int = 0


@dataclass(frozen=True)
class FrameSummary:
    """What one generated frame holds.

    Attributes:
        index: frame number.
        categories: category of each labelled instance, in instance-id order.
        seconds: wall time spent on the frame.
    """

    index: int
    categories: tuple[str, ...]
    seconds: float


@dataclass(frozen=True)
class RunSummary:
    """Outcome of :func:`generate_scenes`.

    Attributes:
        frames: frames written.
        instances: labelled instances per category (all six listed).
        seconds: wall time of the run.
        workers: processes used.
    """

    frames: int
    instances: dict[str, int]
    seconds: float
    workers: int

    @property
    def frames_per_second(self) -> float:
        """Frames per second of wall time."""
        return self.frames / self.seconds if self.seconds > 0 else float("inf")


@dataclass(frozen=True)
class Frame:
    """A rendered frame before writing.

    Attributes:
        color: (H, W, 3) uint8 RGB.
        depth_mm: (H, W) uint16 millimetres.
        mask: (H, W, 3) uint8 NOCS-style instance mask (id in channel 2, 255 background).
        coord: (H, W, 3) uint8 encoded NOCS map (BGR, as written).
        meta: ``_meta.txt`` entries.
        label: the ``_label.json`` document.
        points: (N, P, 3) float32 model points per instance, or None.
        scene: the sampled scene (its objects hold the models).
    """

    color: np.ndarray
    depth_mm: np.ndarray
    mask: np.ndarray
    coord: np.ndarray
    meta: list[MetaEntry]
    label: dict
    points: np.ndarray | None
    scene: Scene


def frame_rng(seed: int, index: int) -> np.random.Generator:
    """The random generator of frame ``index`` of a run with ``seed``."""
    return np.random.default_rng([int(seed), int(index)])


def _sensor_depth(config: GeneratorConfig, result, rng: np.random.Generator) -> np.ndarray:
    """(H, W) metres: the rendered depth through the sensor model (exact without one)."""
    if config.sensor is None:
        return result.depth_m
    return config.sensor.depth(result.depth_m, result.cos_incidence, result.albedo_luma,
                               config.intrinsics.fx, rng)


def render_frame(index: int, config: GeneratorConfig, renderer: Renderer) -> Frame:
    """Sample, render and label one frame (nothing is written)."""
    rng = frame_rng(config.seed, index)
    h, w = config.height, config.width
    depth = None
    for _ in range(20):
        scene = sample_scene(rng, config.intrinsics, w, h, config.scene,
                             f"s{config.seed}f{index:04d}")
        result = renderer.render(scene.items, scene.lighting)
        counts = np.bincount(result.item.reshape(-1) + 1, minlength=len(scene.items) + 1)[1:]
        labelled = [k for k, it in enumerate(scene.items)
                    if it.kind == "object" and counts[k] >= config.min_visible_pixels]
        if not labelled:
            depth = None
            continue
        # The sensor's depth is drawn here, in the same order of random draws as before, so
        # that a frame needing no redraw is unchanged. A view nearer to everything than the
        # sensor's range has no valid depth pixel at all, which no reader accepts: draw again.
        depth = _sensor_depth(config, result, rng)
        if np.any(np.round(depth * 1000.0) >= 1.0):
            break

    lut = np.full(len(scene.items) + 1, 255, np.uint8)  # index 0 <- item -1 (no hit)
    for inst, k in enumerate(labelled, start=1):
        lut[k + 1] = inst
    ids = lut[result.item.astype(np.int32) + 1]
    labelled_px = ids != 255
    mask = np.repeat(ids[:, :, None], 3, axis=2)
    coord = np.zeros((h, w, 3), np.uint8)
    rows = np.flatnonzero(labelled_px.any(axis=1))
    cols = np.flatnonzero(labelled_px.any(axis=0))
    if rows.size:
        box = (slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1))
        coord[box] = encode_nocs_map(result.nocs[box], labelled_px[box])

    rgb = result.rgb
    if depth is None:  # no try labelled an object: the last one's depth, as before
        depth = _sensor_depth(config, result, rng)
    if config.sensor is not None:
        rgb = config.sensor.color(rgb, rng)
    color = np.round(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8)
    depth_mm = np.round(np.clip(depth * 1000.0, 0, 65535)).astype(np.uint16)

    instances, meta, points = [], [], []
    for inst, k in enumerate(labelled, start=1):
        it = scene.items[k]
        shape = it.shape
        pix = ids == inst
        rows = np.flatnonzero(pix.any(axis=1))
        cols = np.flatnonzero(pix.any(axis=0))
        srt = np.eye(4)
        srt[:3, :3] = it.scale * it.rotation
        srt[:3, 3] = it.translation
        handle = 1
        if shape.category == "mug":
            handle = int(int((result.handle & pix).sum()) >= config.handle_min_pixels)
        instances.append({
            "instance_id": inst,
            "category": shape.category,
            "class_id": class_id(shape.category),
            "model_id": shape.model_id,
            "scale": it.scale,
            "rotation": it.rotation,
            "translation": it.translation,
            "sRT": srt,
            "nocs_extent": shape.nocs_extent,
            "nocs_center": shape.nocs_center,
            "size": it.scale * shape.nocs_extent,
            "handle_visibility": handle,
            "visible_pixels": int(pix.sum()),
            "bbox": [int(rows[0]), int(cols[0]), int(rows[-1]) + 1, int(cols[-1]) + 1],
            "tipped": it.tipped,
        })
        meta.append(MetaEntry(inst, class_id(shape.category), shape.model_id))
        if config.model_points > 0:
            points.append(sample_surface(shape.mesh, config.model_points, rng))
    label = {
        "format": LABEL_FORMAT,
        "generator": "spdpose.synth",
        "generator_version": GENERATOR_VERSION,
        "seed": config.seed,
        "frame": index,
        "width": w,
        "height": h,
        "intrinsics": config.intrinsics.to_dict(),
        "depth_unit_m": 0.001,
        "sensor_model": config.sensor is not None,
        "camera": {
            "distance_m": scene.distance_m,
            "elevation_deg": scene.elevation_deg,
            "world_to_camera": scene.world_to_camera,
        },
        "instances": instances,
    }
    pts = np.stack(points).astype(np.float32) if points else None
    if config.model_points > 0 and pts is None:
        pts = np.zeros((0, config.model_points, 3), np.float32)
    return Frame(color, depth_mm, mask, coord, meta, label, pts, scene)


def generate_frame(out: Path, index: int, config: GeneratorConfig, renderer: Renderer
                   ) -> FrameSummary:
    """Render and write frame ``index`` into ``out``."""
    t0 = time.perf_counter()
    frame = render_frame(index, config, renderer)
    write_frame_files(out, index, frame.color, frame.depth_mm, frame.mask, frame.coord,
                      frame.meta, frame.label, config.png_level, frame.points)
    cats = tuple(inst["category"] for inst in frame.label["instances"])
    return FrameSummary(index, cats, time.perf_counter() - t0)


def _run_chunk(out: str, indices: list[int], config: GeneratorConfig, threads: int
               ) -> list[FrameSummary]:
    cv2.setNumThreads(1)
    renderer = Renderer(config.intrinsics, config.width, config.height, threads)
    return [generate_frame(Path(out), i, config, renderer) for i in indices]


def generate_scenes(out: Path, config: GeneratorConfig, frames: int, start: int = 0,
                    workers: int = 1, threads: int | None = None,
                    progress: Callable[[FrameSummary], None] | None = None) -> RunSummary:
    """Generate frames ``start .. start + frames - 1`` into ``out`` (created if missing).

    Args:
        out: output folder; ``intrinsics.json`` is written there too.
        config: the set's parameters.
        frames: number of frames.
        start: index of the first frame.
        workers: processes (1: in this process).
        threads: ray-casting threads per worker; default all cores with one worker, else 1.
        progress: called once per finished frame (in this process).

    Returns:
        A :class:`RunSummary`.
    """
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_intrinsics(out, config.intrinsics, config.width, config.height)
    if threads is None:
        threads = 0 if workers <= 1 else 1
    indices = list(range(start, start + frames))
    summaries: list[FrameSummary] = []

    def done(s: FrameSummary) -> None:
        summaries.append(s)
        if progress is not None:
            progress(s)

    if workers <= 1 or frames <= 1:
        renderer = Renderer(config.intrinsics, config.width, config.height, threads)
        for i in indices:
            done(generate_frame(out, i, config, renderer))
    else:
        chunk = max(1, min(8, frames // (workers * 4)))
        chunks = [indices[i:i + chunk] for i in range(0, frames, chunk)]
        ctx = pool_context(("spdpose.synth.generate",))
        with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = [pool.submit(_run_chunk, str(out), c, config, threads) for c in chunks]
            for fut in as_completed(futures):
                for s in fut.result():
                    done(s)
    counts = dict.fromkeys(CATEGORIES, 0)
    for s in summaries:
        for c in s.categories:
            counts[c] += 1
    return RunSummary(len(summaries), counts, time.perf_counter() - t0, max(1, workers))


def synth_frames(folder: Path, frames: int, seed: int, objects: int | None = None) -> None:
    """Write ``frames`` synthetic NOCS-layout frames (camera25 intrinsics, 640x480, sensor
    noise) into ``folder``, with ``objects`` labelled objects each (None: 1 to 6 at random).
    """
    scene = SceneConfig() if objects is None else SceneConfig(min_objects=int(objects),
                                                             max_objects=int(objects))
    generate_scenes(folder, GeneratorConfig(intrinsics=preset("camera25"), seed=seed,
                                            scene=scene), frames=frames)
