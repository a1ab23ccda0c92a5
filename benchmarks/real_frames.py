"""The bundled pipeline on the real frames of ``../shared/data/real/``, object by object.

    python benchmarks/real_frames.py [--refine none --refine icp] [--model FILE.onnx]
                                     [--shared ../shared/data] [--json OUT.json]

Two frames, correct masks (and, on scene 5, the reference's Mask R-CNN detections and the
default detector's), each ``--refine`` value side by side:
- ``real275-scene5-0001`` has ground-truth poses. Its masks are derived from the ground-truth boxes
  and the depth (:func:`spdpose.evaluation.gt_masks.masks_from_boxes`); each object gets its
  rotation error (y-axis angle for bottles, bowls, cans), translation error, size error and 3D
  IoU (:func:`spdpose.evaluation.per_object.object_errors`).
- ``real275-cppf-demo`` has no ground truth; its hand masks are ``tests/data/real275-cppf-demo/``.
  Each object gets its tilt (the y axis against the table's normal, measured from the depth)
  and its box height over the table against the height its depth points reach.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from spdpose.categories import category_of
from spdpose.detect.detection import Detection, detections_from_files
from spdpose.detect.files import load_detections
from spdpose.evaluation.gt_masks import masks_from_boxes
from spdpose.evaluation.per_object import object_errors
from spdpose.evaluation.readers import document_instances, nocs_label_instances
from spdpose.evaluation.support import box_height, height_above, support_plane, tilt_degrees
from spdpose.geometry.camera import preset
from spdpose.io.safe_pickle import load_pickle
from spdpose.models import default_deformnet
from spdpose.pipeline.predictor import Predictor, load_frame
from spdpose.pipeline.preprocess import mask_bbox

ROOT = Path(__file__).resolve().parents[1]
HAND_MASKS = ROOT / "tests" / "data" / "real275-cppf-demo"


def scene5(predictor: Predictor, folder: Path, detections: str = "gt") -> dict:
    """Per-object errors on the frame with ground truth.

    Args:
        detections: ``gt`` (masks from the ground-truth boxes), ``mrcnn`` (the reference's
            Mask R-CNN detections, all of them, as the reference evaluates) or ``default``
            (what the predictor's default detector finds in the frame).
    """
    frame = load_frame(folder / "0001_color.png", folder / "0001_depth.png", preset("real275"))
    label = load_pickle(folder / "0001_label.pkl")
    gt = nocs_label_instances(label, str(folder / "0001_label.pkl"))
    if detections == "mrcnn":
        dets = load_detections(folder / "0001_mrcnn.pkl", (frame.height, frame.width))
    elif detections == "default":
        dets = None
    else:
        ids = masks_from_boxes(frame.depth.metres, frame.intrinsics, label["poses"],
                               label["size"])
        dets = [Detection(k + 1, category_of(int(c)), 1.0, ids == k + 1, mask_bbox(ids == k + 1))
                for k, c in enumerate(label["class_ids"])]
    doc = predictor.predict(frame, dets, seed=0)
    pred = document_instances(doc.to_dict(), "scene5")
    rows = []
    for e in object_errors(pred, gt):
        obj = doc.objects[e.pred_index] if e.matched else None
        rows.append({"category": e.category, "matched": e.matched, "degrees": e.degrees,
                     "shift_cm": e.shift_cm, "size_error": e.size_error, "iou": e.iou,
                     "refined": bool(obj is not None and obj.refinement
                                     and obj.refinement["accepted"])})
    found = [r for r in rows if r["matched"]]
    deg = np.array([r["degrees"] for r in found])
    cm = np.array([r["shift_cm"] for r in found])
    return {"objects": rows, "matched": len(found),
            "median_degrees": float(np.median(deg)) if found else None,
            "within_10deg_5cm": float(np.sum((deg <= 10) & (cm <= 5)) / len(rows)),
            "median_size_error": (float(np.median([r["size_error"] for r in found]))
                                  if found else None)}


def cppf(predictor: Predictor, folder: Path) -> dict:
    """Tilt and height per object on the frame with hand masks."""
    frame = load_frame(folder / "0000_color.png", folder / "0000_depth.png", preset("real275"))
    dets = detections_from_files(HAND_MASKS / "0000_mask.png", (frame.height, frame.width),
                                 labels_path=HAND_MASKS / "0000_labels.json")
    plane = support_plane(frame.depth.metres, frame.intrinsics)
    doc = predictor.predict(frame, dets, seed=0)
    rows = []
    for det, obj in zip(dets, doc.objects, strict=True):
        seen = height_above(det.mask, frame.depth.metres, frame.intrinsics, plane)
        boxed = box_height(obj.rotation, obj.size, plane)
        rows.append({"category": obj.category, "tilt_degrees": tilt_degrees(obj.rotation, plane),
                     "box_height_m": boxed, "depth_height_m": seen,
                     "height_error": abs(boxed / seen - 1.0),
                     "refined": bool(obj.refinement and obj.refinement["accepted"])})
    return {"objects": rows,
            "median_tilt_degrees": float(np.median([r["tilt_degrees"] for r in rows])),
            "median_height_error": float(np.median([r["height_error"] for r in rows]))}


def main() -> None:  # noqa: D103
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--refine", action="append", help="--refine values (default: none, icp)")
    ap.add_argument("--model", type=Path, help="DeformNet ONNX (default: the bundled one)")
    ap.add_argument("--shared", type=Path, default=ROOT.parent / "shared" / "data")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args()
    real = args.shared / "real"
    model = args.model or default_deformnet()
    results = {}
    for refine in args.refine or ["none", "icp"]:
        predictor = Predictor(model, refine=refine)
        results[refine] = {
            "scene5-0001": scene5(predictor, real / "real275-scene5-0001"),
            "scene5-0001-mrcnn": scene5(predictor, real / "real275-scene5-0001", "mrcnn"),
            "scene5-0001-default": scene5(predictor, real / "real275-scene5-0001", "default"),
            "cppf-demo": cppf(predictor, real / "real275-cppf-demo")}
    for key, title in (("scene5-0001", "masks from the ground-truth boxes"),
                       ("scene5-0001-mrcnn", "the reference's Mask R-CNN detections"),
                       ("scene5-0001-default", "the default detector's detections")):
        print(f"real275-scene5-0001, {title}: rotation error (deg), translation error (cm), "
              "size error, 3D IoU per ground-truth object; * = refinement accepted")
        for refine, res in results.items():
            r = res[key]
            cells = "  ".join(
                f"{o['category']} {o['degrees']:.1f} {o['shift_cm']:.1f} {o['size_error']:.2f} "
                f"{o['iou']:.2f}{'*' if o['refined'] else ''}" if o["matched"]
                else f"{o['category']} missed" for o in r["objects"])
            median = (f"median {r['median_degrees']:.1f} deg, size error "
                      f"{r['median_size_error']:.2f}" if r["matched"] else "nothing matched")
            print(f"  --refine {refine:9s} {r['matched']} of {len(r['objects'])} matched, "
                  f"{100 * r['within_10deg_5cm']:.0f} % within 10deg5cm, {median} | {cells}")
    print("real275-cppf-demo, hand masks: tilt against the table (deg), box height / depth "
          "height - 1")
    for refine, res in results.items():
        r = res["cppf-demo"]
        cells = "  ".join(f"{o['category']} {o['tilt_degrees']:.1f} "
                          f"{o['box_height_m'] / o['depth_height_m'] - 1:+.2f}"
                          f"{'*' if o['refined'] else ''}" for o in r["objects"])
        print(f"  --refine {refine:9s} median tilt {r['median_tilt_degrees']:.1f} deg, height "
              f"error {r['median_height_error']:.2f} | {cells}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
