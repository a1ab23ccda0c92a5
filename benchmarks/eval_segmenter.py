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

``--outcomes`` (RGB-D segmenters only) says instead what became of each ground-truth instance,
per category, at the network's resolution and at the file's default threshold (or the single
``--thresholds`` value given): the rules of :mod:`spdpose.evaluation.outcomes` (found, low
score, wrong category, merged, split, no core, background).
"""

from __future__ import annotations

import argparse
from collections import Counter
from pathlib import Path

import cv2
import numpy as np

from spdpose.categories import CATEGORIES
from spdpose.detect.detection import Detection
from spdpose.detect.onnx_segmenter import SCORE_THRESHOLD_KEY
from spdpose.detect.registry import open_segmenter
from spdpose.detect.rgbd import RgbdSegmenter, foreground_cores, instances_from_logits
from spdpose.errors import InputError
from spdpose.evaluation.outcomes import OUTCOMES, instance_outcome
from spdpose.io.images import read_depth, read_rgb
from spdpose.io.intrinsics import resolve_intrinsics
from spdpose.io.nocs_files import read_instance_mask, read_meta
from spdpose.models.info import set_model_metadata
from spdpose.pipeline.preprocess import mask_bbox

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
        intrinsics, _ = resolve_intrinsics(rgb_path, None, None, None, None, None, None)
        detections = seg.detect(rgb, depth, score_threshold=min(thresholds),
                                intrinsics=intrinsics)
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




def outcome_counts(folder: Path, model: Path, threshold: float | None, frames: int
                   ) -> tuple[dict[str, Counter], Counter, float]:
    """Outcome counts per category, (true, given) category counts of ``wrong category``, and
    the threshold used."""
    seg = open_segmenter(model, threads=1)
    if not isinstance(seg, RgbdSegmenter):
        raise InputError(model, "--outcomes needs an RGB-D segmenter (spdpose.kind "
                         "segmenter-rgbd)")
    threshold = seg.default_score_threshold if threshold is None else threshold
    counts = {c: Counter() for c in CATEGORIES}
    confusion: Counter = Counter()
    for rgb_path in sorted(folder.glob("*_color.png"))[:frames]:
        stem = rgb_path.name[: -len("_color.png")]
        rgb = read_rgb(rgb_path)
        depth = read_depth(folder / f"{stem}_depth.png").metres
        ids = read_instance_mask(folder / f"{stem}_mask.png")
        out = seg.maps(rgb, depth)
        h, w = out.small_depth_m.shape
        ids_small = cv2.resize(ids.astype(np.uint16), (w, h), interpolation=cv2.INTER_NEAREST)
        _, foreground, cores = foreground_cores(out.class_logits, out.boundary_logits,
                                                out.small_depth_m)
        raw = instances_from_logits(out.class_logits, out.boundary_logits, out.small_depth_m,
                                    min_area=seg.min_area)
        found = [(seg.categories[c], score, m) for c, score, m, _ in raw]
        if seg.classifier is not None:
            found = classified(seg, rgb, depth, rgb_path, raw)
        for e in read_meta(folder / f"{stem}_meta.txt"):
            truth = ids_small == e.instance_id
            if not 1 <= e.class_id <= len(CATEGORIES) or not truth.any():
                continue
            category = CATEGORIES[e.class_id - 1]
            outcome, given = instance_outcome(truth, category, foreground, cores, found,
                                              threshold)
            counts[category][outcome] += 1
            if given is not None:
                confusion[category, given] += 1
    return counts, confusion, threshold


def classified(seg: RgbdSegmenter, rgb, depth, rgb_path: Path, raw: list) -> list:
    """The instances ``raw`` (of :func:`instances_from_logits`) with the categories and scores
    of the segmenter's instance classifier, as ``detect`` gives them, masks kept at the
    network's resolution.
    """
    height, width = depth.shape
    dets, foreground = [], []
    for k, (category, score, small, fg) in enumerate(raw):
        mask = cv2.resize(small.astype(np.uint8), (width, height),
                          interpolation=cv2.INTER_NEAREST).astype(bool)
        dets.append(Detection(k, seg.categories[category], score, mask, mask_bbox(mask)))
        foreground.append(fg)
    intrinsics, _ = resolve_intrinsics(rgb_path, None, None, None, None, None, None)
    dets = seg.classifier.classify(rgb, depth, intrinsics, dets, foreground)
    return [(d.category, d.score, small) for d, (_, _, small, _) in zip(dets, raw, strict=True)]


def print_outcomes(counts: dict[str, Counter], confusion: Counter, threshold: float) -> None:
    """The outcome table (Markdown) and the wrong categories given."""
    print(f"outcomes at threshold {threshold:g} (instances at the network's resolution)\n")
    print("| category | instances | " + " | ".join(OUTCOMES) + " |")
    print("|---" * (len(OUTCOMES) + 2) + "|")
    total: Counter = Counter()
    for category, c in counts.items():
        total.update(c)
        print(f"| {category} | {sum(c.values())} | "
              + " | ".join(str(c[o]) for o in OUTCOMES) + " |")
    print(f"| all | {sum(total.values())} | " + " | ".join(str(total[o]) for o in OUTCOMES)
          + " |")
    if confusion:
        print("\nwrong category given: " + ", ".join(
            f"{true} as {given} {n}" for (true, given), n in confusion.most_common()))


def write_default_threshold(model: Path, threshold: float) -> None:
    """Set ``spdpose.score_threshold`` in an ONNX file's metadata (replaced atomically)."""
    set_model_metadata(model, {SCORE_THRESHOLD_KEY: f"{threshold:g}"})


def main() -> None:  # noqa: D103
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("model", type=Path)
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--thresholds", default=None,
                    help="comma-separated score thresholds (default "
                    + ",".join(str(t) for t in THRESHOLDS) + "; with --outcomes one value, "
                    "default the file's own)")
    ap.add_argument("--set-default", action="store_true",
                    help="write the threshold of best F1 into the model's metadata")
    ap.add_argument("--outcomes", action="store_true",
                    help="what became of each ground-truth instance, per category")
    args = ap.parse_args()
    given = args.thresholds
    try:
        thresholds = tuple(sorted(float(t) for t in given.split(","))) if given else THRESHOLDS
    except ValueError:
        ap.error(f"--thresholds must be numbers, got {given}")
    if not all(0.0 <= t <= 1.0 for t in thresholds):
        ap.error(f"--thresholds must lie in [0, 1], got {given}")
    if args.outcomes:
        if args.set_default:
            ap.error("--outcomes and --set-default do not go together")
        if given and len(thresholds) != 1:
            ap.error("--outcomes takes one --thresholds value")
    try:
        if args.outcomes:
            print_outcomes(*outcome_counts(args.folder, args.model,
                                           thresholds[0] if given else None, args.frames))
            return
        tp, n_pred, n_gt = match_counts(args.folder, args.model, thresholds, args.frames)
    except InputError as e:  # a bad model or frame file: one line, as the CLI gives it
        ap.exit(2, f"eval_segmenter.py: {e}\n")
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
