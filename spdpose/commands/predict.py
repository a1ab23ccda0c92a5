"""``spdpose predict``: one RGB-D frame to JSON poses, sizes and PLY reconstructions."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import typer
from rich.table import Table

from spdpose.commands import common
from spdpose.commands.common import (
    check_output_and_detection_options,
    check_sampling_options,
    deformnet_or_default,
    stderr_console,
    user_errors,
)
from spdpose.detect.choice import detector_choice
from spdpose.detect.registry import open_segmenter
from spdpose.errors import InputError
from spdpose.io.intrinsics import resolve_intrinsics
from spdpose.io.outputs import OutputOptions, write_files_atomically
from spdpose.models import default_segmenter
from spdpose.pipeline.refine_options import refine_settings


def _print_table(console, result) -> None:
    table = Table(title=f"{result.stem}: {len(result.objects)} object(s)", show_lines=False)
    for col in ("id", "category", "status"):
        table.add_column(col)
    # Numbers split over lines are hard to read: these two never wrap, and the table fits 80
    # columns with four-digit translations (hence spaces, not ", ", between them).
    table.add_column("t (m)", no_wrap=True)
    table.add_column("size (cm)", no_wrap=True)
    table.add_column("inliers")
    for o in result.objects:
        t = " ".join(f"{v:.3f}" for v in o.translation)
        s = " x ".join(f"{100 * v:.1f}" for v in o.size)
        ratio = "-" if o.inlier_ratio is None else f"{o.inlier_ratio:.2f}"
        table.add_row(str(o.instance_id), o.category, o.status, t, s, ratio)
    console.print(table)


def register(app: typer.Typer) -> None:
    """Add the ``predict`` command to the application."""

    @app.command("predict")
    def predict(
        rgb: Path = typer.Argument(..., help="Colour image (8-bit PNG/JPEG: grey, RGB or RGBA)."),
        depth: Path = typer.Argument(
            ..., help="Depth: uint16 PNG (mm, or see --depth-scale), CAMERA25 3-channel PNG, "
            "or .npy (float metres)."),
        intrinsics: Path | None = typer.Option(
            None, "--intrinsics", "-K", help="Intrinsics file: JSON {fx,fy,cx,cy}, Open3D "
            "camera JSON, or a 3x3 matrix (JSON, text or .npy)."),
        camera: str | None = common.CAMERA_OPTION,
        fx: float | None = common.FX_OPTION,
        fy: float | None = common.FY_OPTION,
        cx: float | None = common.CX_OPTION,
        cy: float | None = common.CY_OPTION,
        depth_scale: float = common.DEPTH_SCALE_OPTION,
        masks: Path | None = typer.Option(
            None, "--masks", help="Instance-id PNG (NOCS: id in the red channel; 0/255 "
            "background). Default: NNNN_mask.png beside an NNNN_color.png."),
        meta: Path | None = typer.Option(
            None, "--meta", help="NOCS _meta.txt: instance_id class_id [synset] model_id."),
        labels: Path | None = typer.Option(
            None, "--labels", help="JSON mapping instance id to category (or {category, score})."),
        detections: Path | None = typer.Option(
            None, "--detections", help="Detections file: NOCS/SPD Mask R-CNN result pickle "
            "(rois, class_ids, scores, masks) or spdpose detections JSON."),
        segmenter: Path | None = typer.Option(
            None, "--segmenter", help="Segmenter ONNX (image-only instance segmenter or RGB-D "
            "segmenter) to detect with."),
        detector: str | None = common.DETECTOR_OPTION,
        score_threshold: float | None = typer.Option(
            None, "--score-threshold", help="Minimum detection score (segmenter, detections). "
            "Default: the segmenter file's own (spdpose.score_threshold; 0.7 for the bundled "
            "one), else 0.5 as the reference."),
        max_objects: int | None = common.MAX_OBJECTS_OPTION,
        model: Path | None = common.MODEL_OPTION,
        nocs_map: Path | None = typer.Option(
            None, "--nocs-map", help="Align this NOCS coordinate PNG instead of running a "
            "network (the NOCS baseline's last stage; a debugging aid)."),
        output: str | None = typer.Option(
            None, "--output", "-o", help="Output folder, or '-' for the JSON document on stdout."),
        overlay: bool = common.OVERLAY_OPTION,
        write_masks: bool = common.WRITE_MASKS_OPTION,
        ply: bool = common.PLY_OPTION,
        ply_frame: str = common.PLY_FRAME_OPTION,
        seed: int = typer.Option(0, "--seed", help="Seed of point sampling and RANSAC."),
        threads: int = typer.Option(0, "--threads", help="Network threads (0: all cores)."),
        device: str = common.DEVICE_OPTION,
        max_window: int = common.MAX_WINDOW_OPTION,
        refine: str | None = common.REFINE_OPTION,
        timings: bool = common.TIMINGS_OPTION,
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No logs on stderr."),
    ) -> None:
        """Estimate pose, metric size and shape of every detected object in one RGB-D frame."""
        from spdpose.detect.default import open_detector
        from spdpose.pipeline.jobs import FrameFiles, predict_files
        from spdpose.pipeline.predictor import Predictor

        console = stderr_console(quiet)
        with user_errors(console):
            model = deformnet_or_default(model, nocs_map is not None, "--nocs-map FILE")
            check_output_and_detection_options(ply_frame, score_threshold, max_objects)
            check_sampling_options(seed, max_window)
            refine_settings(refine)  # an unknown method is a usage error before anything runs
            to_folder = output not in (None, "-")
            if to_folder and Path(output).exists() and not Path(output).is_dir():
                raise InputError(output, "output path exists and is not a folder")
            files = FrameFiles(rgb, depth, masks, meta, labels, nocs_map, detections)
            detector = detector_choice(detector, segmenter, files.has_own_detections())
            if detector == "segmenter" and segmenter is None:
                segmenter = default_segmenter()
                if segmenter is not None:
                    console.print(f"detecting with the bundled segmenter {segmenter.name}",
                                  markup=False)
            elif detector == "geometric":
                console.print("detecting with the geometric detector (what stands on the "
                              "table; --detector segmenter for the learnt one)", markup=False)
            use_detector = segmenter is not None or detector == "geometric"
            if not files.uses_segmenter(use_detector):
                files = files.with_companions()
                if masks is None and detections is None:
                    console.print(f"using masks {files.masks}"
                                  + (f" and meta {files.meta}" if files.meta else ""),
                                  markup=False)
            intr, source = resolve_intrinsics(rgb, intrinsics, camera, fx, fy, cx, cy)
            t0 = time.perf_counter()
            predictor = Predictor(model, threads=threads, max_window=max_window, device=device,
                                  refine=refine)
            seg = (open_segmenter(segmenter, threads=threads) if segmenter is not None
                   else open_detector(detector, threads=threads) if detector == "geometric"
                   else None)
            load_ms = 1e3 * (time.perf_counter() - t0)
            options = OutputOptions(ply=ply and to_folder, ply_frame=ply_frame,
                                    overlay=overlay and to_folder,
                                    masks=write_masks and to_folder)
            result, rendered = predict_files(
                predictor, files, intr, intrinsics_source=source, depth_scale=depth_scale,
                seed=seed, options=options, timings=timings, segmenter=seg,
                score_threshold=score_threshold, max_objects=max_objects)
            if timings:
                console.print(f"model load {load_ms:.0f} ms, frame {result.timings_ms['total']:.0f} ms",
                              markup=False)
            for w in result.warnings:
                console.print(f"warning: {w}", style="yellow", markup=False)
            if output == "-":
                sys.stdout.write(rendered[f"{result.stem}.json"].decode("utf-8"))
                sys.stdout.flush()
            elif output is not None:
                written = write_files_atomically(output, rendered)
                console.print(f"wrote {len(written)} file(s) to {output}", markup=False)
            if output != "-":
                _print_table(console, result)
