"""``spdpose batch``: many RGB-D frames (a folder, a list on stdin or in a file) to the same
documents ``spdpose predict`` writes, with workers, a journal, resume and an optional Ray engine.
"""

from __future__ import annotations

import io
import sys
from pathlib import Path

import typer

from spdpose.batch.discovery import discover_folder, discover_pattern, tasks_from_lines
from spdpose.batch.journal import Journal
from spdpose.batch.types import IntrinsicsSpec, WorkConfig, fixed_intrinsics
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
from spdpose.pipeline.deformnet import DeformNetSession
from spdpose.pipeline.refine_options import refine_settings


def _tasks(source: str, pattern: str | None, out_dir: Path | None, console):
    """The task source and its size (None for a stream) after printing what was found."""
    if source == "-":
        if pattern is not None:
            raise InputError("--pattern", "applies to a folder INPUT, not to stdin")
        console.print("reading frames from stdin, one per line (RGB DEPTH, or a NOCS-style RGB)",
                      markup=False)
        buffer = getattr(sys.stdin, "buffer", None)
        stream = io.TextIOWrapper(buffer, encoding="utf-8", errors="surrogateescape") \
            if buffer is not None else sys.stdin  # odd bytes in file names survive
        return tasks_from_lines(stream), None
    path = Path(source)
    if path.is_file():
        if pattern is not None:
            raise InputError("--pattern", "applies to a folder INPUT, not to a list file")
        try:
            with open(path, encoding="utf-8", errors="surrogateescape") as fh:
                tasks = list(tasks_from_lines(fh))
        except (OSError, UnicodeDecodeError) as err:
            raise InputError(path, f"cannot read the frame list ({err})") from None
        console.print(f"read {len(tasks)} frame(s) from the list {path}", markup=False)
        return tasks, len(tasks)
    if not path.exists():
        raise InputError(path, "input not found (give a folder, a list file, or - for stdin)")
    if pattern is not None:
        report = discover_pattern(path, pattern)
    else:
        report = discover_folder(path, exclude=[out_dir] if out_dir is not None else [])
    console.print(report.describe(), markup=False)
    return report.frames, len(report.frames)


def register(app: typer.Typer) -> None:
    """Add the ``batch`` command to the application."""

    @app.command("batch")
    def batch(
        source: str = typer.Argument(
            ..., metavar="INPUT", help="A folder (NOCS NNNN_color/_depth, color|rgb/ + depth/, "
            "TUM association files), a text file listing frames, or '-' for a list on stdin "
            "(one frame per line: 'RGB DEPTH' or a NOCS-style RGB)."),
        output: str = typer.Option(
            ..., "--output", "-o", help="Output folder (per-frame files, results.jsonl, "
            "errors.jsonl), or '-' for JSON Lines on stdout."),
        pattern: str | None = typer.Option(
            None, "--pattern", help="Glob of the colour images under INPUT (e.g. '**/*_color.png'"
            "), instead of layout discovery; depth by the layout rules."),
        intrinsics: Path | None = typer.Option(
            None, "--intrinsics", "-K", help="Intrinsics file for every frame (default: the "
            "intrinsics.json / camera*.json beside each frame)."),
        camera: str | None = common.CAMERA_OPTION,
        fx: float | None = common.FX_OPTION,
        fy: float | None = common.FY_OPTION,
        cx: float | None = common.CX_OPTION,
        cy: float | None = common.CY_OPTION,
        depth_scale: float = common.DEPTH_SCALE_OPTION,
        model: Path | None = common.MODEL_OPTION,
        segmenter: Path | None = typer.Option(
            None, "--segmenter", help="Instance segmenter ONNX: detections of every frame "
            "(no mask files needed)."),
        detector: str | None = common.DETECTOR_OPTION,
        score_threshold: float | None = typer.Option(
            None, "--score-threshold", help="Minimum detection score (with --segmenter). "
            "Default: the segmenter file's own (spdpose.score_threshold; 0.7 for the bundled "
            "one), else 0.5 as the reference."),
        max_objects: int | None = common.MAX_OBJECTS_OPTION,
        nocs_maps: bool = typer.Option(
            False, "--nocs-maps", help="Align each frame's NNNN_coord.png instead of running a "
            "network (the NOCS baseline's last stage; a debugging aid)."),
        overlay: bool = common.OVERLAY_OPTION,
        write_masks: bool = common.WRITE_MASKS_OPTION,
        ply: bool = common.PLY_OPTION,
        ply_frame: str = common.PLY_FRAME_OPTION,
        seed: int = typer.Option(0, "--seed", help="Seed of every frame (as predict's --seed)."),
        threads: int = typer.Option(
            0, "--threads", help="Network threads per worker (0: the cores shared out)."),
        device: str = common.DEVICE_OPTION,
        max_window: int = common.MAX_WINDOW_OPTION,
        refine: str | None = common.REFINE_OPTION,
        timings: bool = common.TIMINGS_OPTION,
        workers: int = typer.Option(
            1, "--workers", "-j", help="Worker processes (local) or actors (ray); 1: in-process."),
        engine: str = typer.Option("local", "--engine", help="local or ray (the 'ray' extra)."),
        ray_address: str | None = typer.Option(
            None, "--ray-address", help="Ray cluster address (auto, ray://HOST:10001); default: "
            "RAY_ADDRESS, else a local Ray instance."),
        resume: bool = typer.Option(
            False, "--resume", help="Continue a batch in OUT: skip frames whose JSON exists, "
            "redo the others (failed ones included)."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No logs or progress on stderr."),
    ) -> None:
        """Run predict over many frames: a folder, a list file, or stdin; resumable."""
        from spdpose.batch.runner import RunOptions, run_batch

        console = stderr_console(quiet)
        with user_errors(console):
            model = deformnet_or_default(model, nocs_maps, "--nocs-maps")
            check_output_and_detection_options(ply_frame, score_threshold, max_objects)
            check_sampling_options(seed, max_window)
            refine_settings(refine)  # an unknown method is a usage error before any frame
            if workers < 1:
                raise InputError("--workers", f"must be at least 1, got {workers}")
            if engine not in ("local", "ray"):
                raise InputError("--engine", f"must be 'local' or 'ray', got {engine!r}")
            to_stdout = output == "-"
            if to_stdout and resume:
                raise InputError("--resume", "needs an output folder (-o DIR), not stdout")
            out_dir = None if to_stdout else Path(output)
            if out_dir is not None and out_dir.exists() and not out_dir.is_dir():
                raise InputError(out_dir, "output path exists and is not a folder")
            if engine == "ray":
                from spdpose.batch.ray_engine import import_ray

                import_ray()
            spec = IntrinsicsSpec(str(intrinsics) if intrinsics is not None else None, camera,
                                  fx, fy, cx, cy)
            fixed_intrinsics(spec)  # bad options are a usage error before anything runs
            if model is not None:

                DeformNetSession(model, threads=1, device=device)  # bad model: usage error
            if segmenter is not None:

                open_segmenter(segmenter, threads=1)
            detector_choice(detector, segmenter, False)  # a bad --detector: usage error
            config = WorkConfig(
                model=str(model) if model is not None else None, nocs_maps=nocs_maps,
                intrinsics=spec, depth_scale=depth_scale, seed=seed, threads=threads,
                max_window=max_window, ply=ply, ply_frame=ply_frame, overlay=overlay,
                masks=write_masks,
                timings=timings, out_dir=str(out_dir) if out_dir is not None else None,
                segmenter=str(segmenter) if segmenter is not None else None, detector=detector,
                score_threshold=score_threshold, max_objects=max_objects, device=device,
                refine=refine)
            tasks, total = _tasks(source, pattern, out_dir, console)
            journal = Journal(out_dir, resume=resume) if out_dir is not None else None
            if journal is not None and (journal.repaired or journal.partial_removed):
                console.print(f"resume: dropped {journal.repaired} torn journal line(s), removed "
                              f"{journal.partial_removed} partial file(s)", markup=False)
            options = RunOptions(console=console, journal=journal,
                                 stdout=sys.stdout if to_stdout else None, total=total,
                                 progress=not quiet and console.is_terminal)
            try:
                stats = run_batch(tasks, config, options, workers=workers, engine=engine,
                                  ray_address=ray_address)
            except KeyboardInterrupt:
                console.print("interrupted: complete frames are kept; rerun with --resume",
                              markup=False)
                raise typer.Exit(130) from None
            if journal is not None and journal.rerun:
                shown = ", ".join(Path(rgb).name for rgb in journal.rerun[:10])
                more = f" and {len(journal.rerun) - 10} more" if len(journal.rerun) > 10 else ""
                console.print(f"resume: re-did {len(journal.rerun)} journalled frame(s) whose JSON "
                              f"was missing ({shown}{more}); results.jsonl keeps each one's "
                              "newest line", markup=False)
            console.print(stats.table())
            if out_dir is not None:
                console.print(f"results in {out_dir / 'results.jsonl'}"
                              + (f", errors in {out_dir / 'errors.jsonl'}" if stats.failed else ""),
                              markup=False)
        if stats.failed:
            raise typer.Exit(1)
