"""Benchmark of ``spdpose evaluate`` at the size of the REAL275 test set.

Writes a synthetic set (2754 frames, about 15 ground-truth objects and 15 predictions per frame:
noisy copies plus false positives) as spdpose frame documents and synth-style labels into a
temporary folder, then times reading + scoring (``load_inputs`` + ``evaluate``, what the command
does) per IoU mode.

    .venv/bin/python benchmarks/bench_evaluate.py [--frames 2754] [--repeat 3] [--iou fixed ...]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.evaluation import evaluate
from spdpose.evaluation.readers import load_inputs


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _object(rng: np.random.Generator) -> tuple[str, np.ndarray, np.ndarray]:
    extent = rng.uniform(0.4, 1.0, 3)
    extent /= np.linalg.norm(extent)
    m = np.eye(4)
    m[:3, :3] = rng.uniform(0.1, 0.35) * _rotation(rng)
    m[:3, 3] = [rng.uniform(-0.4, 0.4), rng.uniform(-0.3, 0.3), rng.uniform(0.6, 1.4)]
    return CATEGORIES[int(rng.integers(6))], m, extent


def _pred_entry(cat: str, m: np.ndarray, size: np.ndarray, score: float, k: int) -> dict:
    scale = float(np.cbrt(np.linalg.det(m[:3, :3])))
    return {"instance_id": k, "category": cat, "class_id": CATEGORIES.index(cat) + 1,
            "score": score, "bbox": [0, 0, 1, 1], "n_points": 500, "status": "ok",
            "rotation": (m[:3, :3] / scale).tolist(), "translation": m[:3, 3].tolist(),
            "scale": scale, "size": (scale * size).tolist(), "nocs_size": size.tolist(),
            "sRT": m.tolist(), "quaternion": [1, 0, 0, 0], "inlier_ratio": 0.8,
            "reconstruction": None}


def write_set(root: Path, n_frames: int, seed: int = 0) -> tuple[Path, Path]:
    rng = np.random.default_rng(seed)
    pred_dir, gt_dir = root / "pred", root / "gt"
    pred_dir.mkdir()
    gt_dir.mkdir()
    for f in range(n_frames):
        gt, preds = [], []
        for k in range(15):
            cat, m, extent = _object(rng)
            gt.append({"instance_id": k + 1, "category": cat, "class_id": CATEGORIES.index(cat) + 1,
                       "sRT": m.tolist(), "nocs_extent": extent.tolist(),
                       "handle_visibility": int(rng.integers(2))})
            if rng.random() < 0.9:
                noisy = m.copy()
                angle = np.radians(rng.normal(0, 8))
                axis = rng.normal(size=3)
                axis /= np.linalg.norm(axis)
                kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]],
                               [-axis[1], axis[0], 0]])
                rot = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
                noisy[:3, :3] = rot @ m[:3, :3] * rng.uniform(0.9, 1.1)
                noisy[:3, 3] += rng.normal(0, 0.012, 3)
                preds.append(_pred_entry(cat, noisy, extent * rng.uniform(0.85, 1.15, 3),
                                         float(rng.random()), k + 1))
        for k in range(2):
            cat, m, extent = _object(rng)
            preds.append(_pred_entry(cat, m, extent, float(rng.random()), 100 + k))
        name = f"{f:04d}"
        (gt_dir / f"{name}_label.json").write_text(json.dumps(
            {"format": "spdpose-synth-label/1", "instances": gt}))
        doc = {"schema": "spdpose.frame/1", "frame": name,
               "inputs": {"rgb": "c.png", "depth": "d.png", "depth_scale": 1000.0},
               "image": {"width": 640, "height": 480},
               "intrinsics": {"fx": 591.0, "fy": 590.0, "cx": 322.0, "cy": 244.0, "source": "b"},
               "model": {"kind": "deformnet"}, "software": {"spdpose": "bench"}, "seed": 0,
               "timings_ms": None, "warnings": [], "objects": preds}
        (pred_dir / f"{name}.json").write_text(json.dumps(doc))
    return pred_dir, gt_dir


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=2754)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--iou", nargs="+", default=["legacy", "fixed", "exact"])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        pred, gt = write_set(Path(tmp), args.frames)
        print(f"wrote {args.frames} frames in {time.perf_counter() - t0:.1f} s")
        for mode in args.iou:
            times, read_times = [], []
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                inputs = load_inputs(pred, gt)
                t1 = time.perf_counter()
                result = evaluate(inputs.frames, mode)
                times.append(time.perf_counter() - t0)
                read_times.append(t1 - t0)
            n_pred = int(result.n_pred.sum())
            n_gt = int(result.n_gt.sum())
            print(f"{mode:6s}: median {statistics.median(times):.1f} s "
                  f"(reading {statistics.median(read_times):.1f} s; runs "
                  f"{', '.join(f'{t:.1f}' for t in times)}); {n_pred} predictions, {n_gt} GT, "
                  f"mAP 3D50 {result.headline()['mAP']['3D50']:.1f}")


if __name__ == "__main__":
    main()
