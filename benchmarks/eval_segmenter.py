"""The segmenter alone on NOCS-style frames with ground-truth masks: recall, precision and F1 of
its detections (mask IoU > 0.5 with the right category, each ground-truth instance matched at
most once, best IoU first) at several score thresholds.

    python benchmarks/eval_segmenter.py HELDOUT_DIR spdpose/models/segmenter_lite.onnx [--frames 200]

``--set-default`` writes the threshold of best F1 into the model file's metadata
(``spdpose.score_threshold``, the default of ``predict`` and ``batch`` with that segmenter).
Choose it on a validation set made with its own seed, not on the set the accuracy is reported
on:

    spdpose synth scenes valid --frames 100 --seed 98 --model-points 1024
    python benchmarks/eval_segmenter.py valid MODEL --thresholds 0.1,0.2,0.3,0.4,0.5,0.6 --set-default
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from spdpose.categories import CATEGORIES
from spdpose.images import read_depth, read_rgb
from spdpose.nocs_files import read_instance_mask, read_meta
from spdpose.outputs import umask_mode
from spdpose.segment import SCORE_THRESHOLD_KEY, open_segmenter

THRESHOLDS = (0.1, 0.3, 0.5)


def match_counts(folder: Path, model: Path, thresholds: tuple[float, ...], frames: int
                 ) -> tuple[dict[float, int], dict[float, int], int]:
    """(true positives, detections) per threshold, and the number of ground-truth instances."""
    seg = open_segmenter(model, threads=1)
    tp = dict.fromkeys(thresholds, 0)
    n_pred = dict.fromkeys(thresholds, 0)
    n_gt = 0
    for rgb_path in sorted(folder.glob("*_color.png"))[:frames]:
        stem = rgb_path.name[: -len("_color.png")]
        rgb = read_rgb(rgb_path)
        depth = read_depth(folder / f"{stem}_depth.png").metres
        mask = read_instance_mask(folder / f"{stem}_mask.png")
        truth = [(mask == e.instance_id, CATEGORIES[e.class_id - 1])
                 for e in read_meta(folder / f"{stem}_meta.txt")
                 if 1 <= e.class_id <= len(CATEGORIES) and (mask == e.instance_id).any()]
        n_gt += len(truth)
        detections = seg.detect(rgb, depth, score_threshold=min(thresholds))
        for t in thresholds:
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
    return tp, n_pred, n_gt


def write_default_threshold(model: Path, threshold: float) -> None:
    """Set ``spdpose.score_threshold`` in an ONNX file's metadata (replaced atomically)."""
    import onnx

    m = onnx.load(str(model))
    kept = [p for p in m.metadata_props if p.key != SCORE_THRESHOLD_KEY]
    del m.metadata_props[:]
    m.metadata_props.extend(kept)
    m.metadata_props.append(onnx.StringStringEntryProto(key=SCORE_THRESHOLD_KEY,
                                                        value=f"{threshold:g}"))
    fd, tmp = tempfile.mkstemp(prefix=f".{model.name}.", suffix=".part", dir=model.parent)
    os.close(fd)
    try:
        onnx.save(m, tmp)
        os.chmod(tmp, umask_mode())
        os.replace(tmp, model)
    finally:
        Path(tmp).unlink(missing_ok=True)


def main() -> None:  # noqa: D103
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("model", type=Path)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--thresholds", default=",".join(str(t) for t in THRESHOLDS),
                    help="comma-separated score thresholds")
    ap.add_argument("--set-default", action="store_true",
                    help="write the threshold of best F1 into the model's metadata")
    args = ap.parse_args()
    thresholds = tuple(sorted(float(t) for t in args.thresholds.split(",")))
    if not all(0.0 <= t <= 1.0 for t in thresholds):
        ap.error(f"--thresholds must lie in [0, 1], got {args.thresholds}")
    tp, n_pred, n_gt = match_counts(args.folder, args.model, thresholds, args.frames)
    f1 = {}
    for t in thresholds:
        recall, precision = tp[t] / max(n_gt, 1), tp[t] / max(n_pred[t], 1)
        f1[t] = 2 * recall * precision / max(recall + precision, 1e-12)
        print(f"threshold {t}: recall {recall:.3f} precision {precision:.3f} F1 {f1[t]:.3f} "
              f"({tp[t]}/{n_gt} ground truth, {n_pred[t]} detections)")
    best = max(thresholds, key=lambda t: (f1[t], t))
    print(f"best F1 at threshold {best}")
    if args.set_default:
        write_default_threshold(args.model, best)
        print(f"wrote {SCORE_THRESHOLD_KEY} = {best:g} into {args.model}")


if __name__ == "__main__":
    main()
