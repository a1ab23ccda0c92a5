"""Peak memory of refusing oversized files and of long batches (issue 9, BENCHMARKS.md
"Robustness: resource bounds").

    .venv/bin/python benchmarks/robustness_memory.py --frames 1000,10000 --work /tmp/robustness-memory

Every figure is one separate ``spdpose`` process started through ``/usr/bin/time -f %M``, whose
"maximum resident set size" is the process's own peak (``time`` itself is 2 MiB; a Python parent
would pass its own peak on to the child through ``fork``/``exec``):

- ``predict --help``: the command line alone (the pipeline's modules are imported later);
- ``predict`` of a valid 640x480 frame (the analytic box scene of ``tests/scenes.py``, NOCS
  maps): the reference;
- ``predict`` with a genuine 12000x9000 PNG as colour, a 2 GiB depth PNG (a sparse file) and a
  2 GiB uint16 ``.npy`` depth of 40000x25000: refused, exit code 2;
- ``batch --nocs-maps -j 1`` (in one process) over N frames of WxH px (one rendered frame of
  the box scene hard-linked N times into one NOCS folder), ``--no-ply --no-timings -q``. The
  script also samples the process's RSS every 0.5 s and reports it at 10 % and after 90 % of
  the frames, to show that the memory does not grow with the number of frames.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from spdpose.geometry.camera import PRESETS, Intrinsics  # noqa: E402
from tests.robustness.bad_inputs import write_png_stream  # noqa: E402
from tests.scenes import standard_scene, write_frame  # noqa: E402

SPDPOSE = [sys.executable, "-m", "spdpose"]


def timed(args: list, work: Path) -> tuple[int, float, float, str]:
    """Run ``spdpose ARGS`` under ``/usr/bin/time``; (exit code, peak RSS MiB, wall s, last
    stderr line of spdpose)."""
    report = work / "time.txt"
    t0 = time.perf_counter()
    proc = subprocess.run(["/usr/bin/time", "-o", str(report), "-f", "%M", *SPDPOSE,
                           *map(str, args)], capture_output=True, text=True, check=False)
    wall = time.perf_counter() - t0
    peak = int(report.read_text().split()[-1]) / 1024
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    return proc.returncode, peak, wall, lines[-1] if lines else ""


def refusals(work: Path) -> None:
    scene = write_frame(work / "scene", "0000", standard_scene(), PRESETS["real275"])
    base = [scene["depth"], "--nocs-map", scene["coord"], "--masks", scene["mask"], "--meta",
            scene["meta"], "--camera", "real275", "--no-ply"]
    huge_png = write_png_stream(work / "huge_color.png", 12000, 9000)
    huge_depth = work / "huge_depth.png"
    with open(huge_depth, "wb") as fh:
        fh.write(scene["depth"].read_bytes()[:64])
        fh.truncate(2 << 30)
    huge_npy = work / "huge_depth.npy"
    np.lib.format.open_memmap(huge_npy, mode="w+", dtype=np.uint16, shape=(40000, 25000)).flush()
    cases = [
        ("`predict --help` (the CLI, before the pipeline's imports)", ["--help"]),
        ("valid 640x480 frame (reference)", [scene["rgb"], *base]),
        (f"12000x9000 PNG colour ({huge_png.stat().st_size} bytes)", [huge_png, *base]),
        ("2 GiB depth PNG (sparse)", [scene["rgb"], huge_depth, *base[1:]]),
        ("2 GiB uint16 .npy depth, 40000x25000", [scene["rgb"], huge_npy, *base[1:]]),
    ]
    print("| input | exit | peak RSS MiB | wall s | message |")
    print("|---|---|---|---|---|")
    for k, (what, args) in enumerate(cases):
        out = work / f"out{k}"
        code, peak, wall, last = timed(["predict", *args, "-o", out], work)
        last = last.replace(str(work) + "/", "")
        print(f"| {what} | {code} | {peak:.1f} | {wall:.1f} | {last if code else ''} |",
              flush=True)
    for path in (huge_png, huge_depth, huge_npy):
        path.unlink()


def batch(work: Path, n_frames: int, width: int, height: int) -> None:
    """``spdpose batch`` over ``n_frames`` links of one small frame; prints one table row."""
    s = width / 640
    real = PRESETS["real275"]
    intr = Intrinsics(real.fx * s, real.fy * s, real.cx * s, real.cy * s, width, height)
    src = write_frame(work / "one", "0000", standard_scene(), intr, height, width)
    frames = work / f"frames{n_frames}"
    shutil.rmtree(frames, ignore_errors=True)
    frames.mkdir()
    shutil.copy(src["intrinsics"], frames / "intrinsics.json")
    for i in range(n_frames):
        for key, suffix in (("rgb", "color.png"), ("depth", "depth.png"), ("mask", "mask.png"),
                            ("coord", "coord.png"), ("meta", "meta.txt")):
            os.link(src[key], frames / f"{i:05d}_{suffix}")
    out = work / f"out{n_frames}"
    shutil.rmtree(out, ignore_errors=True)
    report = work / "time.txt"
    cmd = ["/usr/bin/time", "-o", str(report), "-f", "%M", *SPDPOSE, "batch", str(frames),
           "-o", str(out), "--nocs-maps", "-j", "1", "--no-ply", "--no-timings", "-q"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    samples: list[tuple[int, float]] = []  # (bytes of results.jsonl, RSS MiB)
    journal = out / "results.jsonl"
    watched = None
    while proc.poll() is None:
        try:
            if watched is None:
                kids = psutil.Process(proc.pid).children()
                watched = kids[0] if kids else None
            if watched is not None:
                rss = watched.memory_info().rss / 2**20
                size = journal.stat().st_size if journal.exists() else 0
                samples.append((size, rss))
        except (psutil.NoSuchProcess, FileNotFoundError):
            pass
        time.sleep(0.5)
    wall = time.perf_counter() - t0
    stderr = proc.stderr.read()
    peak = int(report.read_text().split()[-1]) / 1024
    done = sum(1 for _ in open(journal, encoding="utf-8")) if journal.exists() else 0
    total = journal.stat().st_size if journal.exists() else 1
    early = [r for b, r in samples if b <= 0.10 * total]
    late = [r for b, r in samples if b >= 0.90 * total]
    print(f"| {n_frames} | {width}x{height} | {proc.returncode} | {done} | {wall:.0f} | "
          f"{done / wall:.1f} | {peak:.1f} | {max(early, default=float('nan')):.1f} | "
          f"{max(late, default=float('nan')):.1f} |", flush=True)
    if proc.returncode:
        print(stderr[-2000:], file=sys.stderr)
    shutil.rmtree(frames)
    shutil.rmtree(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/robustness-memory"))
    ap.add_argument("--frames", default="1000,10000", help="comma-separated batch sizes")
    ap.add_argument("--size", default="160x120", help="batch frame size, WxH px")
    ap.add_argument("--skip-refusals", action="store_true")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    if not args.skip_refusals:
        refusals(args.work)
        print()
    width, height = (int(v) for v in args.size.split("x"))
    print("| frames | frame size | exit | frames done | wall s | frames/s | peak RSS MiB "
          "| RSS MiB at <=10 % | RSS MiB after 90 % |")
    print("|---|---|---|---|---|---|---|---|---|")
    for n in (int(v) for v in args.frames.split(",") if v):
        batch(args.work, n, width, height)
    return 0


if __name__ == "__main__":
    sys.exit(main())
