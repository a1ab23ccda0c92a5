"""``spdpose bench``: where a frame's time goes, per stage, per frame and per instance.

The frames are synthetic (``spdpose.synth``, written to a temporary NOCS-layout folder, so that
decoding reads real PNG files) or an existing folder of NOCS-style frames. Each model runs the
real path of ``spdpose predict`` (:func:`spdpose.pipeline.jobs.predict_files`, then the atomic write of
its JSON and PLY files to a scratch folder) over the same frames with the same seeds, so the
answers of several models can be compared object by object (an int8 file against its float32
original, for instance).

Stages (ms): ``decode`` (colour and depth PNG reading and checks), ``detect`` (the segmenter, or
reading the mask and meta files), ``preprocess`` (windows, sampling, colour crops), ``network``
(one onnxruntime batch per frame, softmax and ``A @ M``), ``fit`` (RANSAC-Umeyama of every
instance), ``refine`` (the pose refinement after it, :mod:`spdpose.pipeline.refine`; 0 with ``--refine
none``), ``write`` (rendering and writing the JSON and PLY files) and ``frame`` (all of them).

The compute bound of a network is its GFLOP per instance (:mod:`spdpose.models.info`) divided by
the GFLOP/s of a large float32 matrix product measured in the same run, before and after each
model; ``network_over_bound`` is the measured network time per instance over that bound.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import onnxruntime

from spdpose import models
from spdpose.categories import SYMMETRIC
from spdpose.detect.default import open_detector
from spdpose.detect.registry import open_segmenter
from spdpose.errors import InputError
from spdpose.geometry.rotations import axis_angle_deg, rotation_angle_deg
from spdpose.io.intrinsics import load_intrinsics
from spdpose.io.outputs import OutputOptions, write_files_atomically
from spdpose.models.info import inspect_model
from spdpose.pipeline.jobs import frame_files, predict_files
from spdpose.pipeline.predictor import Predictor
from spdpose.runtime.onnx_session import providers_for
from spdpose.synth.generate import synth_frames

BENCH_SCHEMA = "spdpose.bench/1"
STAGES = ("decode", "detect", "preprocess", "network", "fit", "refine", "write", "frame")


@dataclass
class BenchOptions:
    """What to run.

    Attributes:
        frames: synthetic frames to make (ignored with ``frames_dir``).
        objects: labelled objects placed in each synthetic frame (None: 1 to 6 at random); an
            object that ends up hidden behind others stays unlabelled clutter, so a frame can
            hold fewer.
        seed: seed of the synthetic scenes and of every prediction.
        threads: onnxruntime intra-op threads (0: all cores).
        segmenter: segmenter ONNX file, or ``"geometric"`` for the geometric detector (its
            fallback included, :func:`spdpose.detect.default.open_detector`); None: the frames'
            ground-truth mask files.
        frames_dir: a folder of NOCS-style frames (``NNNN_color.png``, ``_depth.png``,
            ``_mask.png``, ``_meta.txt``, ``intrinsics.json``) instead of synthetic ones.
        device: ``cpu`` or ``cuda`` (the DeformNet; a segmenter runs on the CPU).
        warmup: untimed runs of the first frame before timing.
        matmul_size: side of the square float32 matrix product that measures GFLOP/s.
        refine: the pose refinement, as ``predict --refine`` (None: the library's default).
    """

    frames: int = 20
    objects: int | None = 4
    seed: int = 0
    threads: int = 0
    segmenter: Path | str | None = None
    frames_dir: Path | None = None
    device: str = "cpu"
    warmup: int = 1
    matmul_size: int = 2048
    refine: str | None = None


@dataclass
class _FrameRow:
    stages: dict[str, float]
    n_network: int
    n_fitted: int
    result: object = None


@dataclass
class _ModelRun:
    path: Path
    rows: list[_FrameRow] = field(default_factory=list)
    peak_rss_mb: float = 0.0
    load_ms: float = 0.0


def default_model_paths() -> tuple[Path | None, Path | None]:
    """The bundled default DeformNet and segmenter files, each None when not installed."""
    deformnet = None
    if hasattr(models, "default_deformnet"):
        deformnet = models.default_deformnet()
    folder = Path(models.__file__).parent
    if deformnet is None and (folder / "deformnet_lite.onnx").is_file():
        deformnet = folder / "deformnet_lite.onnx"
    segmenter = None
    if hasattr(models, "default_segmenter"):
        segmenter = models.default_segmenter()
    if segmenter is None and (folder / "segmenter_lite.onnx").is_file():
        segmenter = folder / "segmenter_lite.onnx"
    return deformnet, segmenter


def matmul_gflops(n: int = 2048, repeats: int = 5, threads: int = 0) -> float:
    """Median GFLOP/s of an n x n float32 matrix product (2 n^3 flops) with numpy's BLAS.

    Args:
        n: side of the square matrices.
        repeats: timed products (after one untimed).
        threads: BLAS threads, as the network's intra-op threads (0: all cores). The product
            runs in a child process whose BLAS is started with that many threads (the thread
            count of a BLAS cannot be changed once loaded); 0 runs it here.
    """
    if threads and threads != (os.cpu_count() or 1):

        env = dict(os.environ)
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env[var] = str(int(threads))
        code = ("import sys; from spdpose.bench import matmul_gflops; "
                f"print(matmul_gflops({int(n)}, {int(repeats)}))")
        done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                              text=True, check=True)
        return float(done.stdout.split()[-1])
    rng = np.random.default_rng(0)
    a = rng.random((n, n), dtype=np.float32)
    b = rng.random((n, n), dtype=np.float32)
    a @ b
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t)
    return 2.0 * n**3 / statistics.median(times) / 1e9


def _current_rss_mb() -> float:
    """Resident set size now, MiB (Linux); elsewhere the process's peak so far."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (OSError, ValueError, IndexError):
        return _maxrss_mb(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, sys.platform)


def _maxrss_mb(ru_maxrss: int, platform: str) -> float:
    """``ru_maxrss`` in MiB: macOS reports bytes, Linux and the BSDs kibibytes."""
    return ru_maxrss / 2**20 if platform == "darwin" else ru_maxrss / 1024.0


class RssSampler:
    """Highest resident set size of this process while active, sampled every 5 ms (Linux; the
    process's lifetime peak elsewhere).
    """

    def __init__(self, interval_s: float = 0.005):
        self.interval_s = interval_s
        self.peak_mb = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak_mb = max(self.peak_mb, _current_rss_mb())
            self._stop.wait(self.interval_s)

    def __enter__(self) -> RssSampler:
        self.peak_mb = _current_rss_mb()
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self.peak_mb = max(self.peak_mb, _current_rss_mb())


def spread(values: list[float]) -> dict:
    """Median, 10th/90th percentiles, min and max of a list (ms), rounded; empty: None."""
    if not values:
        return {"median": None, "p10": None, "p90": None, "min": None, "max": None, "n": 0}
    arr = np.asarray(values, dtype=np.float64)
    r = lambda v: round(float(v), 3)  # noqa: E731
    return {"median": r(np.median(arr)), "p10": r(np.percentile(arr, 10)),
            "p90": r(np.percentile(arr, 90)), "min": r(arr.min()), "max": r(arr.max()),
            "n": int(arr.size)}




def _open_segmenter(path: Path | str, threads: int):
    if path == "geometric":
        return open_detector("geometric", threads=threads)
    return open_segmenter(path, threads=threads)


def _run_model(model: Path, files: list, intrinsics, options: BenchOptions, scratch: Path
               ) -> _ModelRun:

    run = _ModelRun(Path(model))
    out_options = OutputOptions(ply=True, overlay=False)
    with RssSampler() as rss:
        t0 = time.perf_counter()
        predictor = Predictor(model, threads=options.threads, device=options.device,
                              refine=options.refine)
        segmenter = (_open_segmenter(options.segmenter, options.threads)
                     if options.segmenter is not None else None)
        if segmenter is not None:  # detections from the segmenter, not from the mask files
            files = [replace(f, masks=None, meta=None) for f in files]
        run.load_ms = 1e3 * (time.perf_counter() - t0)

        def one(f, out_dir: Path) -> _FrameRow:
            t = time.perf_counter()
            result, rendered = predict_files(predictor, f, intrinsics, seed=options.seed,
                                             options=out_options, segmenter=segmenter)
            t_pred = time.perf_counter()
            write_files_atomically(out_dir, rendered)
            t_end = time.perf_counter()
            tm = result.timings_ms
            render_ms = max(0.0, 1e3 * (t_pred - t) - tm["total"])
            stages = {"decode": tm["read"], "detect": tm["detect"],
                      "preprocess": tm.get("preprocess", 0.0), "network": tm.get("network", 0.0),
                      "fit": tm.get("fit", 0.0), "refine": tm.get("refine", 0.0),
                      "write": render_ms + 1e3 * (t_end - t_pred),
                      "frame": 1e3 * (t_end - t)}
            fitted = [o for o in result.objects if o.status != "too_few_points"]
            return _FrameRow(stages, len(fitted), len(fitted), result)

        warm = scratch / "warmup"
        warm.mkdir(exist_ok=True)
        for _ in range(max(0, options.warmup)):
            one(files[0], warm)
        out_dir = scratch / "out"
        out_dir.mkdir(exist_ok=True)
        for f in files:
            run.rows.append(one(f, out_dir))
    run.peak_rss_mb = rss.peak_mb
    return run


def _angle(obj_a, obj_b) -> float:

    if obj_a.category in SYMMETRIC:
        return axis_angle_deg(obj_a.rotation, obj_b.rotation)
    return rotation_angle_deg(obj_a.rotation, obj_b.rotation)


def compare_answers(reference: _ModelRun, other: _ModelRun) -> dict:
    """Per-object differences of ``other``'s answers from ``reference``'s on the same frames:
    rotation (deg; angle of the y axes for symmetric categories), translation (mm, distance)
    and size (mm, largest per-axis difference); objects fitted by both only.
    """
    rot, trans, size = [], [], []
    status_changed = 0
    for ra, rb in zip(reference.rows, other.rows, strict=True):
        for a, b in zip(ra.result.objects, rb.result.objects, strict=True):
            if a.status != b.status:
                status_changed += 1
                continue
            if a.status != "ok":
                continue
            rot.append(_angle(a, b))
            trans.append(1e3 * float(np.linalg.norm(np.asarray(a.translation)
                                                     - np.asarray(b.translation))))
            size.append(1e3 * float(np.abs(np.asarray(a.size) - np.asarray(b.size)).max()))

    def med_max(v):
        return {"median": round(float(np.median(v)), 4) if v else None,
                "max": round(float(np.max(v)), 4) if v else None}

    return {"against": reference.path.name, "objects": len(rot),
            "status_changed": status_changed, "rotation_deg": med_max(rot),
            "translation_mm": med_max(trans), "size_mm": med_max(size)}


def _model_summary(run: _ModelRun, gflop: float | None, rate: float, n_frames: int) -> dict:
    stages = {s: spread([r.stages[s] for r in run.rows]) for s in STAGES}
    net_inst = [r.stages["network"] / r.n_network for r in run.rows if r.n_network]
    fit_inst = [r.stages["fit"] / r.n_fitted for r in run.rows if r.n_fitted]
    pre_inst = [r.stages["preprocess"] / r.n_network for r in run.rows if r.n_network]
    refine_inst = [r.stages["refine"] / r.n_fitted for r in run.rows if r.n_fitted]
    frame = stages["frame"]["median"]
    bound = gflop / rate * 1e3 if gflop else None
    net_med = spread(net_inst)["median"]
    total = sum(r.stages["frame"] for r in run.rows)
    pre_fit = sum(r.stages["preprocess"] + r.stages["fit"] + r.stages["refine"] for r in run.rows)
    n_inst = sum(r.n_network for r in run.rows)
    return {
        "model": run.path.name,
        "path": str(run.path),
        "gflop_per_instance": float(f"{gflop:.4g}") if gflop else None,
        "load_ms": round(run.load_ms, 1),
        "frames": n_frames,
        "instances": n_inst,
        "instances_per_frame": round(n_inst / len(run.rows), 3) if run.rows else None,
        "frame_ms": frame,
        "frames_per_second": round(1e3 * len(run.rows) / total, 3) if total else None,
        "network_ms_per_instance": net_med,
        "compute_bound_ms_per_instance": float(f"{bound:.4g}") if bound else None,
        "network_over_bound": round(net_med / bound, 3) if bound and net_med else None,
        "ransac_ms_per_instance": spread(fit_inst)["median"],
        "refine_ms_per_instance": spread(refine_inst)["median"],
        "preprocess_ms_per_instance": spread(pre_inst)["median"],
        "preprocess_and_fit_share": round(pre_fit / total, 4) if total else None,
        "peak_rss_mb": round(run.peak_rss_mb, 1),
        "stages_ms": stages,
        "per_instance_ms": {"network": spread(net_inst), "fit": spread(fit_inst),
                            "refine": spread(refine_inst), "preprocess": spread(pre_inst)},
    }


def machine() -> dict:
    """The machine and software, for the record."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            names = [ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "numpy": np.__version__, "onnxruntime": onnxruntime.__version__,
            "system": f"{platform.system()} {platform.release()}"}


def _load() -> list[float] | None:
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def run_bench(models: list[Path], options: BenchOptions,
              progress=lambda msg: None) -> dict:
    """Benchmark each DeformNet file over the same frames; returns the JSON document.

    Args:
        models: DeformNet ONNX files; the first is the reference of the answer comparison.
        options: frames, threads, segmenter, ...
        progress: called with a line of text at each step.
    """
    if not models:
        raise InputError(None, "no DeformNet model: pass --model FILE.onnx (this installation "
                         "has no bundled default model)")
    for m in models:
        if not Path(m).is_file():
            raise InputError(m, "model file not found")
    if options.frames < 1:
        raise InputError("--frames", f"must be at least 1, got {options.frames}")
    if options.objects is not None and not 1 <= options.objects <= 6:
        raise InputError("--objects", f"must be 1 to 6, got {options.objects}")

    providers_for(options.device)  # a device this onnxruntime cannot use: say so before any work
    load_before = _load()
    with tempfile.TemporaryDirectory(prefix="spdpose-bench-") as tmp:
        tmp = Path(tmp)
        if options.frames_dir is not None:
            folder = Path(options.frames_dir)
            if not folder.is_dir():
                raise InputError(folder, "frames folder not found")
            files = frame_files(folder)
            source = str(folder)
        else:
            folder = tmp / "frames"
            t = time.perf_counter()
            synth_frames(folder, options.frames, options.seed, options.objects)
            progress(f"made {options.frames} synthetic frames in "
                     f"{time.perf_counter() - t:.1f} s")
            files = frame_files(folder)
            placed = "1-6" if options.objects is None else str(options.objects)
            source = (f"spdpose.synth, seed {options.seed}, camera25 640x480, {placed} objects "
                      "placed per frame")
        intr_file = folder / "intrinsics.json"
        if not intr_file.is_file():
            raise InputError(intr_file, "the frames folder needs an intrinsics.json")
        intrinsics = load_intrinsics(intr_file)
        rates = [matmul_gflops(options.matmul_size, threads=options.threads)]
        runs, infos = [], []
        for m in models:
            info = inspect_model(m)
            if info.kind != "deformnet":
                raise InputError(m, f"not a DeformNet model (kind {info.kind!r})")
            progress(f"timing {Path(m).name} on {len(files)} frames")
            scratch = tmp / f"run{len(runs)}"
            scratch.mkdir()
            runs.append(_run_model(Path(m), files, intrinsics, options, scratch))
            infos.append(info)
            rates.append(matmul_gflops(options.matmul_size, threads=options.threads))
    rate = statistics.median(rates)
    doc = {
        "schema": BENCH_SCHEMA,
        "machine": machine(),
        "load_average": {"before": load_before, "after": _load()},
        "command": " ".join(["spdpose", *sys.argv[1:]]) if sys.argv else "",
        "frames": len(files),
        "frame_source": source,
        "segmenter": str(options.segmenter) if options.segmenter else None,
        "threads": options.threads,
        "device": options.device,
        "seed": options.seed,
        "matmul": {"size": options.matmul_size, "threads": options.threads or os.cpu_count(),
                   "gflops": round(rate, 2),
                   "runs_gflops": [round(r, 2) for r in rates]},
        "models": [],
    }
    for run, info in zip(runs, infos, strict=True):
        summary = _model_summary(run, info.gflop, rate, len(files))
        if run is not runs[0] and infos[0].categories == info.categories:
            summary["answers_vs_first"] = compare_answers(runs[0], run)
        doc["models"].append(summary)
    return doc


def write_json(doc: dict, path: Path) -> None:
    """Write the document (UTF-8, indented)."""
    Path(path).write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
