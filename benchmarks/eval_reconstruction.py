"""Reconstruction quality in the form of the paper's Table 3: Chamfer distance of the
reconstructed models, and of the shape priors, to the ground-truth models, per category.

Inputs: a folder of ``spdpose predict``/``batch`` results made with ground-truth masks and PLY
reconstructions in the NOCS frame (the default ``--ply-frame nocs``), so that each object's
instance id is the ground truth's; and the ``spdpose synth --model-points`` folder whose
``NNNN_points.npy`` holds each instance's model points (NOCS units).

    python benchmarks/eval_reconstruction.py PRED_DIR GT_DIR --model spdpose/models/deformnet_lite.onnx

Prints a table and, with ``--json FILE``, writes the figures. Chamfer distance as in the paper's
Eq. 1 (squared nearest distances, mean each way, NOCS units), reported x 1000.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.io.outputs import read_ply_points
from spdpose.pipeline.deformnet import DeformNetSession


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance of (N, 3) and (M, 3) point sets (squared units)."""
    a64, b64 = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = (a64 ** 2).sum(1)[:, None] + (b64 ** 2).sum(1)[None, :] - 2.0 * a64 @ b64.T
    d = np.maximum(d, 0.0)
    return float(d.min(axis=1).mean() + d.min(axis=0).mean())


def main() -> None:  # noqa: D103
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pred", type=Path)
    ap.add_argument("gt", type=Path)
    ap.add_argument("--model", type=Path, required=True, help="the DeformNet (for its priors)")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    priors = DeformNetSession(args.model, threads=1).priors
    rec: dict[str, list[float]] = {c: [] for c in CATEGORIES}
    pri: dict[str, list[float]] = {c: [] for c in CATEGORIES}
    for doc_path in sorted(args.pred.glob("*.json")):
        doc = json.loads(doc_path.read_text(encoding="utf-8"))
        stem = doc_path.stem
        label_path = args.gt / f"{stem}_label.json"
        points_path = args.gt / f"{stem}_points.npy"
        if not label_path.is_file() or not points_path.is_file():
            continue
        label = json.loads(label_path.read_text(encoding="utf-8"))
        models = np.load(points_path, allow_pickle=False)
        order = {int(inst["instance_id"]): k for k, inst in enumerate(label["instances"])}
        for obj in doc["objects"]:
            k = order.get(int(obj["instance_id"]))
            if k is None or obj.get("reconstruction") is None or obj["status"] != "ok":
                continue
            if label["instances"][k]["category"] != obj["category"]:
                continue
            gt = models[k]
            shape = read_ply_points(args.pred / obj["reconstruction"])
            cat = obj["category"]
            rec[cat].append(chamfer(shape, gt))
            pri[cat].append(chamfer(priors[CATEGORIES.index(cat)], gt))
    rows = {c: {"instances": len(rec[c]),
                "reconstruction_x1000": 1e3 * float(np.mean(rec[c])) if rec[c] else None,
                "prior_x1000": 1e3 * float(np.mean(pri[c])) if pri[c] else None}
            for c in CATEGORIES}
    all_rec = [v for c in CATEGORIES for v in rec[c]]
    all_pri = [v for c in CATEGORIES for v in pri[c]]
    rows["mean"] = {"instances": len(all_rec),
                    "reconstruction_x1000": 1e3 * float(np.mean(all_rec)) if all_rec else None,
                    "prior_x1000": 1e3 * float(np.mean(all_pri)) if all_pri else None}
    print(f"{'category':10s} {'n':>5s} {'recon CD x1e3':>14s} {'prior CD x1e3':>14s}")
    for c, r in rows.items():
        fmt = (lambda v: "-" if v is None else f"{v:.2f}")  # noqa: E731
        print(f"{c:10s} {r['instances']:5d} {fmt(r['reconstruction_x1000']):>14s} "
              f"{fmt(r['prior_x1000']):>14s}")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
