"""The segmenter alone on NOCS-style frames with ground-truth masks: recall and precision of
its detections (mask IoU > 0.5 with the right category, each ground-truth instance matched at
most once, best IoU first) at several score thresholds.

    python benchmarks/eval_segmenter.py HELDOUT_DIR spdpose/models/segmenter_lite.onnx [--frames 200]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from spdpose.categories import CATEGORIES
from spdpose.images import read_depth, read_rgb
from spdpose.nocs_files import read_instance_mask, read_meta
from spdpose.segment import open_segmenter

THRESHOLDS = (0.1, 0.3, 0.5)


def main() -> None:  # noqa: D103
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("model", type=Path)
    ap.add_argument("--frames", type=int, default=200)
    args = ap.parse_args()
    seg = open_segmenter(args.model, threads=1)
    tp = dict.fromkeys(THRESHOLDS, 0)
    n_pred = dict.fromkeys(THRESHOLDS, 0)
    n_gt = 0
    for rgb_path in sorted(args.folder.glob("*_color.png"))[:args.frames]:
        stem = rgb_path.name[: -len("_color.png")]
        rgb = read_rgb(rgb_path)
        depth = read_depth(args.folder / f"{stem}_depth.png").metres
        mask = read_instance_mask(args.folder / f"{stem}_mask.png")
        truth = [(mask == e.instance_id, CATEGORIES[e.class_id - 1])
                 for e in read_meta(args.folder / f"{stem}_meta.txt")
                 if 1 <= e.class_id <= len(CATEGORIES) and (mask == e.instance_id).any()]
        n_gt += len(truth)
        detections = seg.detect(rgb, depth, score_threshold=min(THRESHOLDS))
        for t in THRESHOLDS:
            kept = [d for d in detections if d.score >= t]
            n_pred[t] += len(kept)
            used: set[int] = set()
            for g, category in truth:
                best, best_i = 0.0, None
                for i, d in enumerate(kept):
                    if i in used or d.category != category:
                        continue
                    iou = (g & d.mask).sum() / max((g | d.mask).sum(), 1)
                    if iou > best:
                        best, best_i = iou, i
                if best > 0.5:
                    tp[t] += 1
                    used.add(best_i)
    for t in THRESHOLDS:
        print(f"threshold {t}: recall {tp[t] / max(n_gt, 1):.3f} precision "
              f"{tp[t] / max(n_pred[t], 1):.3f} ({tp[t]}/{n_gt} ground truth, {n_pred[t]} detections)")


if __name__ == "__main__":
    main()
