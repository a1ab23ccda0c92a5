"""How far pose refinement gets with a perfect reconstruction: the ceiling of `--refine icp`.

    python benchmarks/refine_ceiling.py SYNTH_DIR OUT_DIR [--model M]

SYNTH_DIR is a `spdpose synth scenes ... --model-points 1024` folder (its `NNNN_points.npy` hold
each instance's true model points). Every frame is predicted once with ground-truth masks and
`--refine none`; the RANSAC poses are then refined (the default settings) against (a) the
network's reconstruction `M`, as `predict` does, and (b) the true model points, with the sizes
left as they are. The three sets of documents are scored with `spdpose evaluate --iou fixed`.
The refinement here draws its point subsets from a generator of its own, so row (a) is close to,
not equal to, `spdpose batch --refine icp`.
"""

from __future__ import annotations

import argparse
import copy
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from spdpose.detect.detection import detections_from_files
from spdpose.geometry.align import Similarity
from spdpose.io.intrinsics import find_intrinsics_beside, load_intrinsics
from spdpose.models import default_deformnet
from spdpose.pipeline.jobs import FrameFiles
from spdpose.pipeline.predictor import Predictor, load_frame
from spdpose.pipeline.preprocess import crop_window
from spdpose.pipeline.refine import instance_points, refine_pose
from spdpose.pipeline.refine_options import RefineSettings

COLUMNS = ("3D50", "3D75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm")


def main() -> None:  # noqa: D103
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--model", type=Path, default=None)
    args = ap.parse_args()
    predictor = Predictor(args.model or default_deformnet(), refine="none")
    settings = RefineSettings()
    runs = {"none": [], "icp": [], "icp_true_shape": []}
    for rgb in sorted(args.data.glob("*_color.png")):
        files = FrameFiles(rgb, rgb.with_name(rgb.name.replace("_color", "_depth")))
        files = files.with_companions()
        frame = load_frame(files.rgb, files.depth, load_intrinsics(find_intrinsics_beside(rgb)))
        dets = detections_from_files(files.masks, (frame.height, frame.width),
                                     meta_path=files.meta, labels_path=files.labels)
        doc = predictor.predict(frame, dets, seed=0)
        true_shapes = np.load(rgb.with_name(rgb.name.replace("_color.png", "_points.npy")),
                              allow_pickle=False)
        runs["none"].append(doc)
        for run, shapes in (("icp", None), ("icp_true_shape", true_shapes)):
            refined = copy.deepcopy(doc)
            rng = np.random.default_rng(0)
            for k, (det, obj) in enumerate(zip(dets, refined.objects, strict=True)):
                if obj.status != "ok":
                    continue
                window = crop_window(det.bbox, frame.height, frame.width)
                points = instance_points(det.mask, frame.depth.metres, frame.intrinsics,
                                         erode_px=settings.erode_px, window=window)
                result = refine_pose(points, obj.shape if shapes is None else shapes[k],
                                     Similarity(obj.scale, obj.rotation, obj.translation),
                                     frame.depth.metres, frame.intrinsics, settings, rng)
                if result.accepted:
                    t = result.transform
                    obj.rotation, obj.translation, obj.scale = t.rotation, t.translation, t.scale
            runs[run].append(refined)
    print(f"{'run':16s}" + "".join(f"{c:>9s}" for c in COLUMNS) + "     mean")
    for run, docs in runs.items():
        folder = args.out / run
        folder.mkdir(parents=True, exist_ok=True)
        for doc in docs:
            (folder / f"{doc.stem}.json").write_text(doc.to_json())
        score = args.out / f"{run}_fixed.json"
        subprocess.run([sys.executable, "-m", "spdpose", "evaluate", str(folder), str(args.data),
                        "--iou", "fixed", "--json", str(score), "-q"], check=True)
        m_ap = json.loads(score.read_text())["mAP"]
        print(f"{run:16s}" + "".join(f"{m_ap[c]:9.1f}" for c in COLUMNS)
              + f"{sum(m_ap[c] for c in COLUMNS) / len(COLUMNS):9.1f}")


if __name__ == "__main__":
    main()
