"""Frames per second of `spdpose synth` at 640x480: one core vs two workers, median of runs.

    .venv/bin/python benchmarks/bench_synth.py --frames 40 --repeats 3

One core: one process with single-threaded ray casting. Two workers: two processes, each
single-threaded. Both write real files (PNG level 1) into a temporary folder. Also prints where
one frame's time goes (median over the frames of a one-core run).
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from spdpose.geometry.camera import preset
from spdpose.synth.generate import GeneratorConfig, frame_rng, generate_scenes, render_frame
from spdpose.synth.render import Renderer
from spdpose.synth.scene import sample_scene
from spdpose.synth.writer import write_frame_files


def run(config: GeneratorConfig, frames: int, workers: int, repeats: int) -> list[float]:
    fps = []
    for r in range(repeats):
        out = Path(tempfile.mkdtemp(prefix="bench_synth_"))
        try:
            s = generate_scenes(out, config, frames, start=r * frames, workers=workers, threads=1)
            fps.append(s.frames_per_second)
        finally:
            shutil.rmtree(out)
    return fps


def stages(config: GeneratorConfig, frames: int) -> dict[str, float]:
    """Median milliseconds per stage of one frame (one thread)."""
    renderer = Renderer(config.intrinsics, config.width, config.height, threads=1)
    times: dict[str, list[float]] = {}
    out = Path(tempfile.mkdtemp(prefix="bench_synth_"))
    try:
        for i in range(frames):
            t0 = time.perf_counter()
            scene = sample_scene(frame_rng(config.seed, i), config.intrinsics, config.width,
                                 config.height, config.scene, "x")
            t1 = time.perf_counter()
            res = renderer.render(scene.items, scene.lighting)
            t2 = time.perf_counter()
            if config.sensor is not None:
                rng = np.random.default_rng(i)
                config.sensor.depth(res.depth_m, res.cos_incidence, res.albedo_luma,
                                    config.intrinsics.fx, rng)
                config.sensor.color(res.rgb, rng)
            t3 = time.perf_counter()
            f = render_frame(i, config, renderer)
            t4 = time.perf_counter()
            write_frame_files(out, i, f.color, f.depth_mm, f.mask, f.coord, f.meta, f.label,
                              config.png_level)
            t5 = time.perf_counter()
            for k, v in (("scene sampling + shapes", t1 - t0), ("ray casting + shading", t2 - t1),
                         ("sensor model", t3 - t2), ("whole frame, no writing", t4 - t3),
                         ("PNG + JSON writing", t5 - t4)):
                times.setdefault(k, []).append(v * 1000)
    finally:
        shutil.rmtree(out)
    return {k: statistics.median(v) for k, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--exact", action="store_true", help="no sensor model")
    args = ap.parse_args()
    config = GeneratorConfig(preset("camera25"), 640, 480, seed=args.seed)
    if args.exact:
        config = GeneratorConfig(preset("camera25"), 640, 480, seed=args.seed, sensor=None)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"python {platform.python_version()}")
    print(f"{args.frames} frames x {args.repeats} runs, 640x480, "
          f"{'exact' if args.exact else 'sensor model'}")
    load0 = os.getloadavg()[0]
    one = run(config, args.frames, 1, args.repeats)
    two = run(config, args.frames, 2, args.repeats)
    print(f"1-minute load average: {load0:.2f} before, {os.getloadavg()[0]:.2f} after "
          "(anything above 0 is other work sharing the two cores)")
    print("| setting | frames/s (median) | runs |")
    print("|---|---|---|")
    print(f"| one core (1 process, 1 thread) | {statistics.median(one):.1f} | "
          f"{', '.join(f'{x:.1f}' for x in one)} |")
    print(f"| --workers 2 | {statistics.median(two):.1f} | "
          f"{', '.join(f'{x:.1f}' for x in two)} |")
    print("\nper frame, one thread (median ms):")
    for k, v in stages(config, min(args.frames, 20)).items():
        print(f"  {k:28s} {v:7.1f}")


if __name__ == "__main__":
    main()
