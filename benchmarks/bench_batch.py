"""Throughput and peak memory of ``spdpose batch``: 1 and 2 workers and the Ray engine.

    .venv/bin/python benchmarks/bench_batch.py --frames 40 --work /tmp/bench_batch

Frames come from ``spdpose synth scenes`` (falling back to the analytic box scenes of
``tests/scenes.py``). Correspondences from ``--nocs-maps`` and from DeformNet-contract ONNX
models built with ``tests/onnx_models.py`` (no trained default model exists yet): ``tiny``
(n_pts 128, nv 64, crop 32) and ``contract`` (the official sizes: 1024, 1024, 192).

Each run is a separate ``spdpose batch`` process (``--no-timings -q``) over ``--frames``
frames (links to ``--distinct`` rendered ones, in turn). The script polls ``results.jsonl``: the
steady rate is the frames finished between 25 % and 90 % of the run over the time between those
points (no start-up: model loads, worker and Ray start; Ray's per-block bursts of at most 4
frames average out). It samples the process tree (workers, Ray's daemons and actors) every
0.25 s: the peak of its summed proportional set size (PSS) and the CPU seconds of its processes.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
SPDPOSE = [sys.executable, "-m", "spdpose"]


@dataclass
class Measurement:
    mode: str
    engine: str
    workers: int
    frames: int
    failed: int
    wall_s: float
    total_fps: float
    peak_mib: float
    cpu_ms_per_frame: float
    load_avg: float
    steady_fps: float = 0.0


def make_frames(folder: Path, n: int) -> str:
    if (folder / "intrinsics.json").is_file() and len(list(folder.glob("*_color.png"))) == n:
        return "reused"
    shutil.rmtree(folder, ignore_errors=True)
    res = subprocess.run([*SPDPOSE, "synth", "scenes", str(folder), "-n", str(n), "-j", "2"],
                         capture_output=True, text=True, cwd=ROOT)
    if res.returncode == 0:
        return "spdpose synth scenes"
    sys.path.insert(0, str(ROOT))
    from spdpose.geometry.camera import PRESETS
    from tests.scenes import standard_scene, write_frame

    for i in range(n):
        write_frame(folder, f"{i:04d}", standard_scene(), PRESETS["real275"], seed=i)
    return "tests/scenes.write_frame"


def cycled(folder: Path, dest: Path, distinct: int, n: int) -> Path:
    """A folder of ``n`` frames that link to the ``distinct`` frames of ``folder`` in turn."""
    shutil.rmtree(dest, ignore_errors=True)
    dest.mkdir(parents=True)
    (dest / "intrinsics.json").symlink_to(folder / "intrinsics.json")
    for i in range(n):
        for f in folder.glob(f"{i % distinct:04d}_*"):
            (dest / f.name.replace(f"{i % distinct:04d}_", f"{i:05d}_", 1)).symlink_to(f)
    return dest


def make_models(folder: Path) -> dict[str, Path]:
    sys.path.insert(0, str(ROOT))
    from tests.onnx_models import build_tiny_deformnet

    folder.mkdir(parents=True, exist_ok=True)
    return {"tiny": build_tiny_deformnet(folder / "tiny.onnx"),
            "contract": build_tiny_deformnet(folder / "contract.onnx", nv=1024, n_pts=1024, crop=192)}


def _tree_sample(proc: psutil.Process, cpu: dict[int, float]) -> float:
    """PSS of the process tree in MiB; updates ``cpu`` (pid: user + system s, last seen)."""
    total = 0
    try:
        procs = [proc, *proc.children(recursive=True)]
    except psutil.Error:
        return 0.0
    for p in procs:
        try:
            with p.oneshot():
                total += p.memory_full_info().pss
                times = p.cpu_times()
                cpu[p.pid] = times.user + times.system
        except psutil.Error:
            continue
    return total / 2**20


def measure(frames: Path, out: Path, mode: str, mode_args: list[str], engine: str,
            workers: int) -> Measurement:
    shutil.rmtree(out, ignore_errors=True)
    cmd = [*SPDPOSE, "batch", str(frames), "-o", str(out), *mode_args, "-j", str(workers),
           "--engine", engine, "--no-timings", "-q"]
    results = out / "results.jsonl"
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
    ps = psutil.Process(proc.pid)
    peak, load, marks = 0.0, [], {}
    total = len(list(frames.glob("*_color.png")))
    lo, hi = max(1, total // 4), max(2, (total * 9) // 10)
    next_mem = 0.0
    cpu: dict[int, float] = {}
    while proc.poll() is None:
        now = time.perf_counter()
        if now >= next_mem:
            peak = max(peak, _tree_sample(ps, cpu))
            load.append(os.getloadavg()[0])
            next_mem = now + 0.25
        n = results.read_bytes().count(b"\n") if results.is_file() else 0
        for k in (lo, hi):
            if n >= k and k not in marks:
                marks[k] = (now, n)
        time.sleep(0.02)
    wall = time.perf_counter() - t0
    n_last = results.read_bytes().count(b"\n") if results.is_file() else 0
    errors = out / "errors.jsonl"
    failed = errors.read_bytes().count(b"\n") if errors.is_file() else 0
    cpu_ms = 1e3 * sum(cpu.values()) / max(n_last, 1)
    steady = 0.0
    if lo in marks and hi in marks and marks[hi][0] > marks[lo][0]:
        steady = (marks[hi][1] - marks[lo][1]) / (marks[hi][0] - marks[lo][0])
    return Measurement(mode, engine, workers, n_last, failed, round(wall, 2),
                       round(n_last / wall, 3), round(peak, 1), round(cpu_ms, 1),
                       round(sum(load) / max(len(load), 1), 2), round(steady, 3))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=200)
    parser.add_argument("--distinct", type=int, default=40, help="Rendered frames (reused in turn).")
    parser.add_argument("--work", type=Path, default=Path("/tmp/bench_batch"))
    parser.add_argument("--modes", default="nocs-maps,tiny,contract")
    parser.add_argument("--runs", default="local:1,local:2,ray:2",
                        help="engine:workers pairs, comma-separated")
    parser.add_argument("--json", type=Path, default=None, help="Also write the results here.")
    args = parser.parse_args()

    source = make_frames(args.work / "frames", args.distinct)
    frames = cycled(args.work / "frames", args.work / "batch", args.distinct, args.frames)
    models = make_models(args.work / "models")
    print(f"frames: {args.frames} ({args.distinct} distinct, {source}); cores: {os.cpu_count()}",
          file=sys.stderr)
    mode_args = {"nocs-maps": ["--nocs-maps"], "tiny": ["-m", str(models["tiny"])],
                 "contract": ["-m", str(models["contract"])]}
    rows = []
    for mode in args.modes.split(","):
        for run in args.runs.split(","):
            engine, workers = run.split(":")
            m = measure(frames, args.work / f"out-{mode}-{engine}-{workers}", mode, mode_args[mode],
                        engine, int(workers))
            rows.append(m)
            print(json.dumps(asdict(m)), file=sys.stderr)
    print("| mode | engine | workers | frames | wall s | frames/s (steady) | frames/s (incl. start) "
          "| peak PSS MiB | CPU ms/frame | load avg |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for m in rows:
        print(f"| {m.mode} | {m.engine} | {m.workers} | {m.frames} | {m.wall_s} | {m.steady_fps} | "
              f"{m.total_fps} | {m.peak_mib} | {m.cpu_ms_per_frame} | {m.load_avg} |")
    if args.json is not None:
        args.json.write_text(json.dumps([asdict(m) for m in rows], indent=2) + "\n")


if __name__ == "__main__":
    main()
