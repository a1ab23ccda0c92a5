"""Check ``spdpose export maskrcnn`` end to end, in the environment that has torchvision.

CI does not run this command: torchvision needs the torch it was built for (torch 2.14.1 with
torchvision 0.29.1 on x86_64, a CUDA build of about 5.5 GB; PyPI has no CPU build of torchvision
for the suite's torch 2.13.0), so its tests (``tests/train/test_maskrcnn.py``) skip there. This script
does what they do, with timings, for a user who has that environment:

    python -m venv mrcnn-env && mrcnn-env/bin/pip install -e '.[maskrcnn]'
    mrcnn-env/bin/python benchmarks/check_maskrcnn_export.py [--out DIR] [--variant v1|v2]
        [--rgb RGB --depth DEPTH --camera real275] [--runs 5]

1. a torchvision Mask R-CNN with random weights (7 classes, 480/640 resize) is saved as a
   state_dict and exported with ``spdpose export maskrcnn`` (its own verification included);
2. the ONNX segmenter and torchvision detect on one frame (``spdpose synth`` makes one unless
   ``--rgb/--depth`` are given): the same number of detections and scores within 1e-4;
3. ``spdpose predict --segmenter`` with the bundled DeformNet writes a document that follows the
   frame schema.

It prints each check and the times (export, median detection in torchvision and onnxruntime)
and exits 1 when a check fails. The unit tests run in the same environment too:
``mrcnn-env/bin/pip install pytest hypothesis && mrcnn-env/bin/python -m pytest
tests/train/test_maskrcnn.py``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jsonschema
import numpy as np

from spdpose.detect.onnx_segmenter import OnnxSegmenter
from spdpose.io.images import read_rgb
from spdpose.io.outputs import frame_stem
from spdpose.io.results import frame_schema


def _spdpose(*args: object) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "spdpose", *map(str, args)],
                          capture_output=True, text=True, check=False)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, help="keep the files here (default: a temporary folder)")
    parser.add_argument("--variant", choices=["v1", "v2"], default="v1")
    parser.add_argument("--rgb", type=Path)
    parser.add_argument("--depth", type=Path)
    parser.add_argument("--camera", default="real275", help="intrinsics preset of --rgb/--depth")
    parser.add_argument("--runs", type=int, default=5, help="detections timed per runtime")
    args = parser.parse_args()
    try:
        import torch
        import torchvision
    except ImportError as err:
        print(f"needs torch and torchvision ({err}); see this script's docstring", file=sys.stderr)
        return 2

    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        failures: list[str] = []

        def check(ok: bool, what: str) -> None:
            print(f"{'ok  ' if ok else 'FAIL'} {what}")
            if not ok:
                failures.append(what)

        print(f"torch {torch.__version__}, torchvision {torchvision.__version__}")
        if args.rgb is None:
            res = _spdpose("synth", out / "frame", "--frames", "1", "--seed", "0", "-q")
            if res.returncode != 0:
                print(res.stderr, file=sys.stderr)
                return 1
            rgb, depth = out / "frame" / "0000_color.png", out / "frame" / "0000_depth.png"
            camera = "camera25"
        else:
            rgb, depth, camera = args.rgb, args.depth, args.camera

        torch.manual_seed(0)
        build = (torchvision.models.detection.maskrcnn_resnet50_fpn if args.variant == "v1"
                 else torchvision.models.detection.maskrcnn_resnet50_fpn_v2)
        model = build(weights=None, weights_backbone=None, num_classes=7, min_size=480,
                      max_size=640).eval()
        ckpt, onnx_path = out / f"maskrcnn_{args.variant}.pth", out / f"maskrcnn_{args.variant}.onnx"
        torch.save(model.state_dict(), ckpt)
        t0 = time.perf_counter()
        res = _spdpose("export", "maskrcnn", ckpt, "-o", onnx_path, "--num-classes", "7",
                       "--min-size", "480", "--max-size", "640")
        export_s = time.perf_counter() - t0
        check(res.returncode == 0 and onnx_path.is_file(),
              f"export ({export_s:.1f} s): {res.stderr.strip().splitlines()[-1:]}")
        if failures:
            return 1

        image_np = read_rgb(rgb)
        image = torch.from_numpy(image_np.transpose(2, 0, 1).astype(np.float32) / 255.0)
        torch_ms = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            with torch.no_grad():
                ref = model([image])[0]
            torch_ms.append((time.perf_counter() - t0) * 1e3)
        seg = OnnxSegmenter(onnx_path)
        onnx_ms = []
        for _ in range(args.runs):
            t0 = time.perf_counter()
            dets = seg.detect(image_np, score_threshold=0.0)
            onnx_ms.append((time.perf_counter() - t0) * 1e3)
        # torchvision keeps a detection whose pasted mask is empty; the segmenter drops it
        keep = [k for k in range(len(ref["scores"])) if (ref["masks"][k, 0] >= 0.5).any()]
        check(len(dets) == len(keep), f"{len(dets)} detections, torchvision {len(keep)}")
        ref_scores = sorted((float(ref["scores"][k]) for k in keep), reverse=True)
        got_scores = [d.score for d in dets]
        worst = (float(np.abs(np.subtract(got_scores, ref_scores)).max())
                 if got_scores and len(got_scores) == len(ref_scores) else float("nan"))
        check(worst <= 1e-4, f"scores within 1e-4 of torchvision's (largest difference {worst:.2g})")

        res = _spdpose("predict", rgb, depth, "--camera", camera, "--segmenter", onnx_path,
                       "--score-threshold", "0", "--max-objects", "5", "-o", out / "pred")
        doc_path = out / "pred" / f"{frame_stem(rgb)}.json"
        ok = res.returncode == 0 and doc_path.is_file()
        if ok:
            doc = json.loads(doc_path.read_text())
            try:
                jsonschema.validate(doc, frame_schema())
            except jsonschema.ValidationError as err:
                ok = False
                print(err.message, file=sys.stderr)
        said = "a valid document" if ok else res.stderr.strip().splitlines()[-1:]
        check(ok, f"predict --segmenter: {said}")
        print(f"detection on {image_np.shape[1]}x{image_np.shape[0]}, median of {args.runs}: "
              f"torchvision {statistics.median(torch_ms):.0f} ms, onnxruntime "
              f"{statistics.median(onnx_ms):.0f} ms")
        return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
