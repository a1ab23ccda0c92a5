"""Helpers shared by the command modules: error reporting, the stderr console, and the options
that ``predict`` and ``batch`` share.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.text import Text

from spdpose.errors import InputError, SpdposeError
from spdpose.models import default_deformnet


class _LogConsole(Console):
    """A Console whose messages stay one line each when its file is not a terminal.

    Off a terminal Rich lays everything out for 80 columns, so a message with a long path was
    split over two lines of a redirected log, where grep and readers of the log expect one.
    Text (a ``str`` or ``Text``) is printed soft-wrapped there; tables and other renderables
    keep their layout.
    """

    def print(self, *objects: Any, soft_wrap: bool | None = None, **kwargs: Any) -> None:  # noqa: D102
        if (soft_wrap is None and objects and not self.is_terminal
                and all(isinstance(o, str | Text) for o in objects)):
            soft_wrap = True
        super().print(*objects, soft_wrap=soft_wrap, **kwargs)


def stderr_console(quiet: bool = False) -> Console:
    """A Rich console on stderr (stdout is reserved for machine-readable output); off a
    terminal each message is one line, however long.
    """
    return _LogConsole(stderr=True, quiet=quiet, highlight=False)


@contextlib.contextmanager
def user_errors(console: Console) -> Iterator[None]:
    """Turn the project's documented errors into one line on stderr and exit code 2."""
    try:
        yield
    except SpdposeError as err:
        # --quiet silences logs, never the reason for exit code 2.
        out = stderr_console() if console.quiet else console
        out.print(Text.assemble(("error: ", "bold red"), str(err)), soft_wrap=True)
        raise typer.Exit(2) from None


def deformnet_or_default(model: Path | None, nocs: bool, nocs_usage: str) -> Path | None:
    """The DeformNet to load: ``model``, else the bundled default; None with NOCS maps.

    Args:
        model: the ``--model`` option.
        nocs: whether NOCS maps replace the network.
        nocs_usage: how that option is written, for messages (``--nocs-map FILE``).

    Raises:
        InputError: both were given, or neither and no default model is installed.
    """
    if model is not None and nocs:
        raise InputError(None, f"give either --model or {nocs_usage.split()[0]}, not both")
    if nocs:
        return None
    if model is None:

        model = default_deformnet()
        if model is None:
            raise InputError(
                None, f"no DeformNet model: pass --model FILE.onnx or {nocs_usage} "
                "(this installation has no bundled default model)")
    return model


def check_output_and_detection_options(ply_frame: str, score_threshold: float | None,
                                       max_objects: int | None) -> None:
    """Refuse bad ``--ply-frame``, ``--score-threshold`` and ``--max-objects`` values."""
    if ply_frame not in ("nocs", "camera"):
        raise InputError("--ply-frame", f"must be 'nocs' or 'camera', got {ply_frame!r}")
    if max_objects is not None and max_objects < 1:
        raise InputError("--max-objects", f"must be at least 1, got {max_objects}")
    if score_threshold is not None and not 0.0 <= score_threshold <= 1.0:
        raise InputError("--score-threshold", f"must be in [0, 1], got {score_threshold}")


#: The smallest ``--max-window``: a square of 6 x 6 px holds the 32 valid pixels an instance
#: needs (``spdpose.pipeline.preprocess.MIN_POINTS``).
MIN_WINDOW = 6


def check_sampling_options(seed: int, max_window: int) -> None:
    """Refuse bad ``--seed`` and ``--max-window`` values before any frame is read."""
    if seed < 0:  # numpy's generators refuse negative seeds with a ValueError
        raise InputError("--seed", f"must be a non-negative integer, got {seed}")
    if max_window < MIN_WINDOW:  # a smaller window cannot hold MIN_POINTS pixels
        raise InputError("--max-window", f"must be at least {MIN_WINDOW} px, got {max_window}")


# Options that predict and batch share (Typer builds each command its own click option from
# the one OptionInfo).
CAMERA_OPTION = typer.Option(None, "--camera", help="Preset: real275 or camera25.")
FX_OPTION = typer.Option(None, "--fx", help="Focal length x, px.")
FY_OPTION = typer.Option(None, "--fy", help="Focal length y, px.")
CX_OPTION = typer.Option(None, "--cx", help="Principal point x, px.")
CY_OPTION = typer.Option(None, "--cy", help="Principal point y, px.")
DEPTH_SCALE_OPTION = typer.Option(
    1000.0, "--depth-scale", help="Integer depth units per metre (1000: mm; TUM: 5000).")
MODEL_OPTION = typer.Option(None, "--model", "-m", help="DeformNet ONNX file.")
MAX_OBJECTS_OPTION = typer.Option(
    None, "--max-objects", help="Keep at most this many detections, best first.")
DETECTOR_OPTION = typer.Option(
    None, "--detector", help="What detects the objects when the frame brings no masks or "
    "detections: geometric (default: what stands on the table, no training; falls back to the "
    "segmenter when the depth shows no table) or segmenter (the bundled learnt RGB-D one).")
OVERLAY_OPTION = typer.Option(False, "--overlay", help="Also write <stem>_overlay.png.")
WRITE_MASKS_OPTION = typer.Option(
    False, "--write-masks", help="Also write <stem>_mask.png: the detections' instance masks in "
    "the NOCS convention (id in the red channel, 255 elsewhere), reusable with --masks.")
PLY_OPTION = typer.Option(True, "--ply/--no-ply", help="Write PLY reconstructions.")
PLY_FRAME_OPTION = typer.Option(
    "nocs", "--ply-frame", help="PLY frame: nocs (model frame) or camera (posed, m).")
DEVICE_OPTION = typer.Option(
    "cpu", "--device", help="Where the DeformNet runs: cpu, or cuda (needs the "
    "onnxruntime-gpu package).")
MAX_WINDOW_OPTION = typer.Option(
    440, "--max-window", help="Cap of the square crop window, px (reference: 440).")
REFINE_OPTION = typer.Option(
    None, "--refine", help="Pose refinement after RANSAC-Umeyama: icp (default: rigid ICP of "
    "the observed points to the reconstruction, kept only where it fits better), icp-scale "
    "(the scale free too) or none (the paper's pipeline; published numbers need it). See "
    "docs/refine.md.")
TIMINGS_OPTION = typer.Option(
    True, "--timings/--no-timings",
    help="Record per-stage times; --no-timings makes the JSON byte-identical across runs.")

