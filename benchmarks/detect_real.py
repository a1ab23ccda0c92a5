"""Detectors on real and held-out synthetic frames: objects found with the right category,
false objects, and time per frame.

    python benchmarks/detect_real.py [--detector geometric --detector segmenter]
                                     [--shared ../shared/data] [--synth DIR] [--json OUT.json]
                                     [--overlays DIR]

Real frames (``--shared``/real):
- ``real275-cppf-demo``: hand-drawn instance masks and categories of its six objects
  (``tests/data/real275-cppf-demo/``).
- ``real275-scene5-0001``: masks from its ground-truth boxes and the depth
  (:func:`spdpose.evaluation.gt_masks.masks_from_boxes`).
- ``primesense-open3d`` 00000-00004: no object of the six categories; every detection is false.

An object is found when a detection of its category has mask or box IoU >= 0.5 with it (each
detection matched at most once, greedily by IoU); a detection matching no object is false. Both
real frames are scored on the pixels with depth only: the true masks (the hand masks are drawn
on the colour image, the scene5 ones derived from the depth) and a detection's mask and box
count only those pixels (the larger IoU wins).

Synthetic frames (``--synth``, a folder written by ``spdpose synth scenes``; e.g. ``--frames 60
--seed 97``): recall of the objects standing on the table (not tipped over), with and without
the category, and false detections.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from spdpose.categories import category_of
from spdpose.detect.categorise import categorise, classifier_probabilities, size_likelihoods
from spdpose.detect.detection import Detection, detections_from_files
from spdpose.detect.geometric import (
    GeometricDetector,
    NoSupportPlane,
    scene_geometry,
    segment_of_mask,
    working_frame,
)
from spdpose.detect.registry import open_segmenter
from spdpose.evaluation.gt_masks import masks_from_boxes
from spdpose.geometry.camera import Intrinsics, preset
from spdpose.io.intrinsics import load_intrinsics
from spdpose.io.nocs_files import read_instance_mask
from spdpose.io.safe_pickle import load_pickle
from spdpose.models import default_segmenter
from spdpose.pipeline.predictor import Frame, load_frame
from spdpose.pipeline.preprocess import mask_bbox

ROOT = Path(__file__).resolve().parents[1]
HAND_MASKS = ROOT / "tests" / "data" / "real275-cppf-demo"
IOU = 0.5

#: (category, (H, W) bool mask) per ground-truth object.
Truth = list[tuple[str, np.ndarray]]


def box_iou(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> float:
    """IoU of two (y1, x1, y2, x2) boxes (exclusive ends)."""
    inter = max(0, min(a[2], b[2]) - max(a[0], b[0])) * max(0, min(a[3], b[3]) - max(a[1], b[1]))
    area = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / area if area > 0 else 0.0


def overlap(det: Detection, mask: np.ndarray, valid: np.ndarray | None = None) -> float:
    """The larger of mask IoU and box IoU; with ``valid`` (H, W) bool, the mask IoU counts
    only those pixels (the real frames' true masks hold only pixels with depth, a detection's
    also the depth holes inside its outline).
    """
    dm = det.mask if valid is None else det.mask & valid
    union = int((dm | mask).sum())
    m = int((dm & mask).sum()) / union if union else 0.0
    box = mask_bbox(dm) if dm.any() else det.bbox
    return max(m, box_iou(det.bbox, mask_bbox(mask)), box_iou(box, mask_bbox(mask)))


def match(dets: list[Detection], truth: Truth, valid: np.ndarray | None = None
          ) -> tuple[list[tuple[str, str | None, float]], list[Detection]]:
    """Each object's matched detection (greedy by decreasing IoU, IoU >= 0.5, any category;
    ``valid``: see :func:`overlap`).

    Returns:
        (category, matched detection's category or None, IoU) per object; the detections that
        matched no object.
    """
    pairs = sorted(((overlap(d, m, valid), g, i) for g, (_, m) in enumerate(truth)
                    for i, d in enumerate(dets)), reverse=True)
    got: dict[int, tuple[int, float]] = {}
    used: set[int] = set()
    for iou, g, i in pairs:
        if iou >= IOU and g not in got and i not in used:
            got[g] = (i, iou)
            used.add(i)
    rows = [(c, dets[got[g][0]].category if g in got else None, got[g][1] if g in got else 0.0)
            for g, (c, _) in enumerate(truth)]
    return rows, [d for i, d in enumerate(dets) if i not in used]


def real_frames(shared: Path) -> Iterator[tuple[str, Frame, Truth]]:
    """The real frames with their ground truth (empty for the PrimeSense frames)."""
    real = shared / "real"
    cppf = real / "real275-cppf-demo"
    frame = load_frame(cppf / "0000_color.png", cppf / "0000_depth.png", preset("real275"))
    dets = detections_from_files(HAND_MASKS / "0000_mask.png", (frame.height, frame.width),
                                 labels_path=HAND_MASKS / "0000_labels.json")
    seen = frame.depth.metres > 0
    yield "real275-cppf-demo", frame, [(d.category, d.mask & seen) for d in dets]
    s5 = real / "real275-scene5-0001"
    frame = load_frame(s5 / "0001_color.png", s5 / "0001_depth.png", preset("real275"))
    label = load_pickle(s5 / "0001_label.pkl")
    ids = masks_from_boxes(frame.depth.metres, frame.intrinsics, label["poses"], label["size"])
    yield "real275-scene5-0001", frame, [(category_of(int(c)), ids == k + 1)
                                         for k, c in enumerate(label["class_ids"])]
    prime = real / "primesense-open3d"
    camera = load_intrinsics(prime / "camera_primesense.json")
    for k in range(5):
        frame = load_frame(prime / "color" / f"{k:05d}.jpg", prime / "depth" / f"{k:05d}.png",
                           camera)
        yield f"primesense-{k:05d}", frame, []


def synth_frames(folder: Path) -> Iterator[tuple[str, Frame, Truth, list[bool]]]:
    """Frames of a ``spdpose synth scenes`` folder: ground truth and which objects are tipped."""
    for label_path in sorted(folder.glob("*_label.json")):
        stem = label_path.name[:-len("_label.json")]
        label = json.loads(label_path.read_text())
        frame = load_frame(folder / f"{stem}_color.png", folder / f"{stem}_depth.png",
                           Intrinsics(**label["intrinsics"]))
        ids = read_instance_mask(folder / f"{stem}_mask.png")
        objs = [(i["category"], ids == i["instance_id"], bool(i["tipped"]))
                for i in label["instances"] if (ids == i["instance_id"]).any()]
        yield stem, frame, [(c, m) for c, m, _ in objs], [t for _, _, t in objs]


def run(detector, frame: Frame) -> tuple[list[Detection], float, bool]:
    """Detections, milliseconds, and whether the geometric detector found no support plane."""
    start = time.perf_counter()
    try:
        dets = detector.detect(frame.rgb, frame.depth.metres, intrinsics=frame.intrinsics)
        no_plane = False
    except NoSupportPlane:
        dets, no_plane = [], True
    return dets, 1e3 * (time.perf_counter() - start), no_plane


def overlay(frame: Frame, dets: list[Detection], path: Path) -> None:
    """The frame with each detection's mask tinted, its box and its label."""
    img = frame.rgb[..., ::-1].copy()
    rng = np.random.default_rng(1)
    for d in dets:
        colour = rng.integers(60, 255, 3)
        img[d.mask] = (0.45 * img[d.mask] + 0.55 * colour).astype(np.uint8)
        y1, x1, y2, x2 = d.bbox
        cv2.rectangle(img, (x1, y1), (x2 - 1, y2 - 1), (255, 255, 255), 1)
        cv2.putText(img, f"{d.category} {d.score:.2f}", (x1 + 2, y1 + 12),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1)
    cv2.imwrite(str(path), img)


def evaluate(name: str, detector, shared: Path, synth: Path | None,
             overlays: Path | None) -> dict:
    """The detection table of one detector."""
    out: dict = {"real": {}, "synthetic": None}
    for frame_name, frame, truth in real_frames(shared):
        dets, ms, no_plane = run(detector, frame)
        rows, false = match(dets, truth, frame.depth.metres > 0)
        out["real"][frame_name] = {
            "objects": len(truth), "right": sum(p == c for c, p, _ in rows),
            "found_any_category": sum(p is not None for _, p, _ in rows),
            "false": len(false), "no_plane": no_plane, "ms": ms,
            "matches": [{"category": c, "detected_as": p, "iou": round(iou, 3)}
                        for c, p, iou in rows],
            "false_categories": [d.category for d in false]}
        if overlays is not None:
            overlay(frame, dets, overlays / f"{name}-{frame_name}.png")
    if synth is not None:
        standing = found = right = false = no_planes = 0
        times = []
        for _, frame, truth, tipped in synth_frames(synth):
            dets, ms, no_plane = run(detector, frame)
            times.append(ms)
            no_planes += no_plane
            rows, unmatched = match(dets, truth)
            false += len(unmatched)
            for (c, p, _), tip in zip(rows, tipped, strict=True):
                if not tip:
                    standing += 1
                    found += p is not None
                    right += p == c
        out["synthetic"] = {"frames": len(times), "standing": standing, "found": found,
                            "right": right, "false": false, "no_plane": no_planes,
                            "median_ms": float(np.median(times)) if times else None}
    return out


def categoriser_table(shared: Path, synth: Path | None) -> dict:
    """Categories of the true masks (standing objects on synthetic frames): the classifier
    alone, the metric size alone, and their product (the geometric detector's rule).
    """
    det = GeometricDetector()
    s = det.settings
    frames = [(n, f, t) for n, f, t in real_frames(shared) if t]
    if synth is not None:
        frames += [(n, f, [o for o, tip in zip(t, tipped, strict=True) if not tip])
                   for n, f, t, tipped in synth_frames(synth)]
    counts = {"real": {}, "synthetic": {}}
    for name, frame, truth in frames:
        key = "synthetic" if name[0].isdigit() else "real"
        geo = scene_geometry(*working_frame(frame.depth.metres, frame.intrinsics,
                                            s.work_stride), s)
        if geo is None:
            continue
        dets, segs = [], []
        for k, (cat, mask) in enumerate(truth, start=1):
            seg = segment_of_mask(geo, mask[::s.work_stride, ::s.work_stride])
            if seg is not None and mask.any():
                dets.append(Detection(k, cat, 1.0, mask, mask_bbox(mask)))
                segs.append(seg)
        if not dets:
            continue
        probs = classifier_probabilities(det.classifier, frame.rgb, frame.depth.metres,
                                         frame.intrinsics, dets)
        likes = np.stack([size_likelihoods(g.top, g.diam) for g in segs])
        for rule, (p, lk) in {"classifier": (probs, np.ones_like(probs)),
                              "size": (np.ones_like(probs), likes),
                              "classifier x size": (probs, likes)}.items():
            row = counts[key].setdefault(rule, [0, 0])
            for d, (cat, _) in zip(dets, categorise(p, lk), strict=True):
                row[0] += cat == d.category
                row[1] += 1
    return counts


def open_detector(name: str):
    """A detector by its ``--detector`` name."""
    if name == "geometric":
        return GeometricDetector()
    return open_segmenter(default_segmenter())


def main() -> None:  # noqa: D103
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--detector", action="append", choices=("geometric", "segmenter"),
                    help="detectors to compare (default: geometric, segmenter)")
    ap.add_argument("--shared", type=Path, default=ROOT.parent / "shared" / "data")
    ap.add_argument("--synth", type=Path, help="a spdpose synth scenes folder")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    ap.add_argument("--overlays", type=Path, help="write each real frame's detections here")
    args = ap.parse_args()
    if args.overlays is not None:
        args.overlays.mkdir(parents=True, exist_ok=True)
    results = {}
    for name in args.detector or ["geometric", "segmenter"]:
        results[name] = evaluate(name, open_detector(name), args.shared, args.synth,
                                 args.overlays)
    print("real frames: objects found with the right category (any category) / objects, "
          "false objects, ms per frame")
    for name, res in results.items():
        for frame_name, r in res["real"].items():
            flag = " (no support plane)" if r["no_plane"] else ""
            print(f"  {name:9s} {frame_name:20s} {r['right']}({r['found_any_category']})/"
                  f"{r['objects']}  false {r['false']}  {r['ms']:.0f} ms{flag}")
        syn = res["synthetic"]
        if syn:
            print(f"  {name:9s} synthetic {syn['frames']} frames: standing objects found "
                  f"{100 * syn['found'] / syn['standing']:.1f} % ({syn['found']}/"
                  f"{syn['standing']}), right category {100 * syn['right'] / syn['standing']:.1f}"
                  f" %, false {syn['false']}, no plane {syn['no_plane']}, median "
                  f"{syn['median_ms']:.0f} ms")
    results["categoriser"] = categoriser_table(args.shared, args.synth)
    print("categories of the true masks (real: cppf-demo hand masks, scene5 boxes' masks):")
    for key, rows in results["categoriser"].items():
        print(f"  {key:9s} " + "  ".join(f"{rule} {r[0]}/{r[1]}" for rule, r in rows.items()))
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
