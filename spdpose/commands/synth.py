"""``spdpose synth``: synthetic NOCS-style RGB-D scenes and the procedural shape collection.

Sub-commands: ``scenes`` (the default, so ``spdpose synth OUT --frames N`` works), ``shapes``
(the shape collection with its variety statistics) and ``check`` (pose recovered from the files
against the labels).
"""

from __future__ import annotations

from pathlib import Path

import click
import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table
from typer.core import TyperGroup

from spdpose.categories import CATEGORIES
from spdpose.commands.common import stderr_console, user_errors
from spdpose.errors import InputError
from spdpose.geometry.camera import PRESETS, Intrinsics, preset
from spdpose.io.intrinsics import load_intrinsics


class _ScenesByDefault(TyperGroup):
    """A group whose default sub-command is ``scenes``: ``synth OUT ...`` = ``synth scenes OUT``."""

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        if args and args[0] not in self.commands and args[0] not in ("--help", "-h"):
            args = ["scenes", *args]
        return super().parse_args(ctx, args)


def resolve_camera(camera: str | None, intrinsics_path: Path | None, width: int | None,
                   height: int | None) -> tuple[Intrinsics, int, int]:
    """The intrinsics and image size a run uses.

    A preset is rescaled to ``--width/--height`` when they differ from its own 640x480; an
    intrinsics file must match the requested size when it states one.
    """
    if camera is not None and intrinsics_path is not None:
        raise InputError("--intrinsics", "give either --camera or --intrinsics, not both")
    if intrinsics_path is not None:
        intr = load_intrinsics(intrinsics_path)
        w = width or intr.width or 640
        h = height or intr.height or 480
        intr.check_image(w, h, intrinsics_path)
        return Intrinsics(intr.fx, intr.fy, intr.cx, intr.cy, w, h), w, h
    base = preset(camera or "camera25")
    w, h = width or base.width, height or base.height
    if (w, h) == (base.width, base.height):
        return base, w, h
    sx, sy = w / base.width, h / base.height
    return Intrinsics(base.fx * sx, base.fy * sy, (base.cx + 0.5) * sx - 0.5,
                      (base.cy + 0.5) * sy - 0.5, w, h), w, h


def _check_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise InputError(out, "output path exists and is not a folder")


def _progress(console: Console) -> Progress:
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeRemainingColumn(), console=console, transient=True)


def scenes(
    out: Path = typer.Argument(..., help="Output folder (created; files of the same frame "
                               "numbers are overwritten)."),
    frames: int = typer.Option(10, "--frames", "-n", min=1, help="Number of frames."),
    seed: int = typer.Option(0, "--seed", "-s", min=0, help="Seed of the set."),
    start: int = typer.Option(0, "--start", min=0, help="Number of the first frame."),
    width: int | None = typer.Option(None, "--width", min=16, max=8192,
                                     help="Image width, px (default: the camera's, 640)."),
    height: int | None = typer.Option(None, "--height", min=16, max=8192,
                                      help="Image height, px (default: the camera's, 480)."),
    camera: str | None = typer.Option(None, "--camera",
                                      help=f"Camera preset ({', '.join(PRESETS)}; default "
                                      "camera25)."),
    intrinsics: Path | None = typer.Option(None, "--intrinsics",
                                           help="Intrinsics file (JSON, Open3D, 3x3 text)."),
    workers: int = typer.Option(1, "--workers", "-j", min=1, max=256,
                                help="Worker processes."),
    sensor: bool = typer.Option(True, "--sensor/--exact",
                                help="Depth sensor model and colour noise, or exact depth."),
    rgb_noise: float = typer.Option(0.004, "--rgb-noise", min=0.0, max=0.2,
                                    help="Colour noise sigma (full scale 1) of the sensor "
                                    "model; 0 keeps PNGs small."),
    max_objects: int = typer.Option(6, "--max-objects", min=1, max=20,
                                    help="Most labelled objects per frame."),
    png_level: int = typer.Option(1, "--png-level", min=0, max=9,
                                  help="PNG compression level (1 fast, 9 small)."),
    model_points: int = typer.Option(0, "--model-points", min=0, max=100000,
                                     help="Also write NNNN_points.npy with this many model "
                                     "surface points per instance."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar or summary."),
) -> None:
    """Render synthetic RGB-D frames in the NOCS layout, with JSON labels."""
    from spdpose.synth.generate import GeneratorConfig, generate_scenes
    from spdpose.synth.scene import SceneConfig
    from spdpose.synth.sensor import SensorModel

    console = stderr_console(quiet)
    with user_errors(console):
        _check_out(out)
        intr, w, h = resolve_camera(camera, intrinsics, width, height)
        config = GeneratorConfig(
            intr, w, h, seed, SensorModel(rgb_sigma=rgb_noise) if sensor else None,
            SceneConfig(max_objects=max_objects), png_level, model_points=model_points,
        )
        with _progress(console) as bar:
            task = bar.add_task("synth", total=frames)
            summary = generate_scenes(out, config, frames, start=start, workers=workers,
                                      progress=lambda _s: bar.advance(task))
        table = Table(title=f"{summary.frames} frames -> {out}", show_edge=False)
        for cat in CATEGORIES:
            table.add_column(cat, justify="right")
        table.add_column("all", justify="right")
        table.add_row(*(str(summary.instances[c]) for c in CATEGORIES),
                      str(sum(summary.instances.values())))
        console.print(table)
        console.print(f"{summary.seconds:.1f} s, {summary.frames_per_second:.1f} frames/s, "
                      f"{summary.workers} worker(s), seed {seed}, "
                      f"{'sensor model' if sensor else 'exact depth'}, {w}x{h}")


def shapes(
    out: Path = typer.Argument(..., help="Output folder (created)."),
    per_category: int = typer.Option(20, "--per-category", "-n", min=1, max=100000,
                                     help="Models per category."),
    seed: int = typer.Option(0, "--seed", "-s", min=0, help="Seed of the collection."),
    points: int = typer.Option(2048, "--points", min=1, max=1000000,
                               help="Surface points per model in points.npy."),
    category: list[str] | None = typer.Option(None, "--category", "-c",
                                              help="Only these categories (repeatable)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar or summary."),
) -> None:
    """Write the procedural shape collection (meshes, surface points, variety statistics)."""
    from spdpose.synth.collection import generate_collection

    console = stderr_console(quiet)
    with user_errors(console):
        _check_out(out)
        cats = tuple(category) if category else CATEGORIES
        for c in cats:
            if c not in CATEGORIES:
                raise InputError("--category", f"unknown category {c!r} "
                                 f"(known: {', '.join(CATEGORIES)})")
        with _progress(console) as bar:
            task = bar.add_task("shapes", total=per_category * len(cats))
            summary = generate_collection(out, per_category, seed, points, cats,
                                          progress=lambda _c, _i: bar.advance(task))
        table = Table(title=f"shape variety ({per_category} models per category, seed {seed})",
                      show_edge=False)
        for col in ("category", "extent x y z (mean)", "(std)", "CD median", "p10-p90",
                    "floor"):
            table.add_column(col, justify="right")
        for c, v in summary.variety.items():
            table.add_row(c, " ".join(f"{m:.2f}" for m in v.extent_mean),
                          " ".join(f"{m:.2f}" for m in v.extent_std), f"{v.chamfer_median:.4f}",
                          f"{v.chamfer_p10:.3f}-{v.chamfer_p90:.3f}", f"{v.chamfer_floor:.4f}")
        console.print(table)
        console.print(f"{sum(summary.models.values())} models in {summary.seconds:.1f} s; "
                      f"index {summary.index_path}")


def check(
    folder: Path = typer.Argument(..., help="A folder written by spdpose synth scenes."),
    seed: int = typer.Option(0, "--seed", "-s", min=0, help="Seed of the RANSAC fits."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Print nothing on success."),
) -> None:
    """Check that NOCS maps, depth and labels agree (pose recovered from the files)."""
    from spdpose.synth.verify import check_frame

    console = stderr_console(quiet)
    with user_errors(console):
        if not folder.is_dir():
            raise InputError(folder, "not a folder")
        frames = sorted(int(p.name[:-11]) for p in folder.glob("*_label.json")
                        if p.name[:-11].isdigit())
        if not frames:
            raise InputError(folder, "holds no NNNN_label.json files")
        rng = np.random.default_rng(seed)
        try:
            results = [c for i in frames for c in check_frame(folder, i, rng)]
        except AssertionError as err:
            raise InputError(folder, str(err)) from None
        rot = np.array([c.rotation_error_deg for c in results])
        tra = np.array([c.translation_error_m for c in results]) * 1000.0
        sca = np.array([c.scale_error_rel for c in results]) * 100.0
        table = Table(title=f"{len(frames)} frames, {len(results)} instances", show_edge=False)
        for col in ("", "median", "90 %", "max"):
            table.add_column(col, justify="right")
        for name, v in (("rotation (deg)", rot), ("translation (mm)", tra), ("scale (%)", sca)):
            table.add_row(name, *(f"{x:.3f}" for x in np.percentile(v, [50, 90, 100])))
        console.print(table)


def register(app: typer.Typer) -> None:
    """Add the ``synth`` command group to the application."""
    group = typer.Typer(
        cls=_ScenesByDefault,
        help="Synthetic NOCS-style RGB-D scenes and shapes ('synth OUT' = 'synth scenes OUT').",
        no_args_is_help=True,
    )
    group.command("scenes")(scenes)
    group.command("shapes")(shapes)
    group.command("check")(check)
    app.add_typer(group, name="synth")
