"""``spdpose evaluate``: NOCS mAP of predictions against ground truth (docs/evaluate.md)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import typer

from spdpose.commands.common import stderr_console, user_errors
from spdpose.errors import InputError
from spdpose.evaluation import IOU_MODES, evaluate_with_errors
from spdpose.evaluation import evaluate as run_evaluation
from spdpose.evaluation.errors import summarize
from spdpose.evaluation.readers import load_inputs
from spdpose.evaluation.report import print_errors, print_table, result_document, write_plot


def _show_missing(console, kind: str, names: list[str]) -> None:
    if names:
        more = f" ... ({len(names) - 5} more)" if len(names) > 5 else ""
        console.print(f"{len(names)} frame(s) {kind}, not scored: {', '.join(names[:5])}{more}")


def register(app: typer.Typer) -> None:
    """Add the ``evaluate`` command to the application."""

    @app.command("evaluate")
    def evaluate(
        pred: Path = typer.Argument(
            ..., help="Predictions: a folder of spdpose frame JSON documents, one JSON Lines "
            "file, or a folder of reference result pickles (results_*.pkl; then no GT)."),
        gt: Path | None = typer.Argument(
            None, help="Ground truth: a folder of spdpose synth labels (NNNN_label.json) or a "
            "NOCS dataset folder (NNNN_label.pkl, or the NOCS gts pickles)."),
        iou: str = typer.Option(
            "fixed", "--iou", help="3D IoU: legacy (the published routine, axis bug included: "
            "gives numbers comparable with published tables), fixed (bug corrected, default) or "
            "exact (oriented-box intersection)."),
        json_out: str | None = typer.Option(
            None, "--json", help="Write the metrics as JSON to FILE, or '-' for stdout."),
        plot: Path | None = typer.Option(
            None, "--plot", help="Write the AP curves (IoU, rotation, translation) as a PNG."),
        accuracy: bool = typer.Option(
            False, "--accuracy", help="Also print the accuracy table (matched / predictions)."),
        errors: bool = typer.Option(
            False, "--errors", help="Also report, per category, the median IoU, rotation, "
            "translation and size errors of the pairs the pose metrics score (matched at IoU > "
            "0.1), the size split into scale and extents; in the JSON as 'errors'."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No table or logs on stderr."),
    ) -> None:
        """Score predictions with the NOCS metrics: 3D IoU and pose AP per category and mAP."""
        console = stderr_console(quiet)
        with user_errors(console):
            t0 = time.perf_counter()
            if iou not in IOU_MODES:
                raise InputError("--iou", f"must be one of {', '.join(IOU_MODES)}, got {iou!r}")
            if plot is not None and plot.suffix.lower() not in ("", ".png"):
                raise InputError("--plot", f"the plot is a PNG file, got {plot.name!r}")
            inputs = load_inputs(pred, gt)
            _show_missing(console, "have predictions but no ground truth", inputs.only_predictions)
            _show_missing(console, "have ground truth but no predictions", inputs.only_ground_truth)
            if errors:
                result, pairs = evaluate_with_errors(inputs.frames, iou)
                summary = summarize(pairs)
            else:
                result, summary = run_evaluation(inputs.frames, iou), None
            print_table(console, result, accuracy)
            if summary is not None:
                print_errors(console, summary, iou, result.thresholds.pose_iou)
            doc = result_document(result, inputs)
            if summary is not None:
                doc["errors"] = summary
            text = json.dumps(doc, indent=1, allow_nan=False) + "\n"
            if json_out == "-":
                sys.stdout.write(text)
            elif json_out is not None:
                try:
                    Path(json_out).write_text(text, encoding="utf-8")
                except OSError as err:
                    raise InputError(json_out, f"cannot write ({err.strerror or err})") from None
                console.print(f"wrote {json_out}")
            if plot is not None:
                console.print(f"wrote {write_plot(result, plot)}")
            console.print(f"{result.n_frames} frame(s) evaluated in "
                          f"{time.perf_counter() - t0:.1f} s ({inputs.source})")
