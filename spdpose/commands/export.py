"""``spdpose export``: turn checkpoints into self-describing ONNX model files."""

from __future__ import annotations

from pathlib import Path

import typer

from spdpose.commands.common import stderr_console, user_errors
from spdpose.errors import InputError

_SCOPE_HELP = ("Part of the network made int8: backbone (the ResNet; the scope that moves the "
               "answers least: 0.6-1.2 degrees and under 1 mm, median, in BENCHMARKS.md), "
               "backbone+up1, psp, all (faster, answers moved by degrees).")


def _quantize(console, model: Path, out: Path, frames: int, method: str, scope: str) -> None:
    """Write the int8 version of a float32 DeformNet file and say what it is."""
    from spdpose.models.quantize import quantize_deformnet

    rep = quantize_deformnet(model, out, frames=frames, method=method, scope=scope)
    console.print(
        f"wrote {rep.path} (int8, {rep.size_bytes / 2**20:.1f} MiB; calibrated on "
        f"{rep.calibration_instances} instances of {rep.calibration_frames} synthetic frames; "
        f"max |float32 - int8| there: assignment {rep.max_abs_diff_assign:.3g}, deformation "
        f"{rep.max_abs_diff_deltas:.3g}). Measure its answers before use: spdpose bench "
        f"--model {model} --model {rep.path}", markup=False)


def register(app: typer.Typer) -> None:
    """Add the ``export`` command group to the application."""
    export = typer.Typer(help="Export checkpoints to ONNX model files.", no_args_is_help=True)
    app.add_typer(export, name="export")

    @export.command("deformnet")
    def deformnet(
        checkpoint: Path = typer.Argument(..., help="DeformNet checkpoint (.pth state_dict)."),
        priors: Path = typer.Option(..., "--priors", help="Shape priors .npy (n_cat, nv, 3)."),
        output: Path = typer.Option(..., "--output", "-o", help="The ONNX file to write."),
        categories: str | None = typer.Option(
            None, "--categories", help="Comma-separated category names in cat_id order "
            "(default: bottle,bowl,camera,can,laptop,mug)."),
        name: str | None = typer.Option(None, "--name", help="Model name for result documents."),
        select_rows: bool = typer.Option(
            True, "--select-rows/--all-rows", help="Compute only the selected category's rows "
            "of the last layers (same outputs, fewer FLOPs) or all of them as the reference."),
        split_heads: bool = typer.Option(
            True, "--split-heads/--no-split-heads", help="With --select-rows, add the global "
            "features to the heads' first layers as a per-instance bias instead of repeating "
            "them at every point (same outputs, fewer FLOPs)."),
        quantize: str | None = typer.Option(
            None, "--quantize", help="Also write an int8 model (onnxruntime static "
            "quantisation calibrated on synthetic frames) beside OUTPUT as NAME_int8.onnx."),
        calibration_frames: int = typer.Option(
            16, "--calibration-frames", help="Synthetic frames that calibrate --quantize."),
        int8_scope: str = typer.Option("backbone", "--int8-scope", help=_SCOPE_HELP),
    ) -> None:
        """Export a DeformNet checkpoint (official or spdpose's) with its priors.

        Then verified: each onnxruntime output within 1e-4 + 1e-5 x its largest |value| of PyTorch's.
        """
        console = stderr_console()
        with user_errors(console):
            from spdpose.train import require_torch

            require_torch()
            from spdpose.train.export import VERIFY_ATOL, export_checkpoint
            from spdpose.train.onnx_export import VERIFY_RTOL

            if quantize is not None and quantize != "int8":
                raise InputError("--quantize", f"only 'int8' is supported, got {quantize!r}")
            cats = [c.strip() for c in categories.split(",")] if categories else None
            report = export_checkpoint(checkpoint, priors, output, categories=cats, name=name,
                                       select_rows=select_rows, split_heads=split_heads)
            console.print(
                f"wrote {report.path} ({report.n_params / 1e6:.2f} M parameters); "
                f"max |PyTorch - onnxruntime|: assignment {report.max_abs_diff_assign:.2e}, "
                f"deformation {report.max_abs_diff_deltas:.2e} (limit {VERIFY_ATOL:g} + "
                f"{VERIFY_RTOL:g} x the output's largest |value|)",
                markup=False)
            if quantize is not None:
                _quantize(console, report.path,
                          report.path.with_name(f"{report.path.stem}_int8.onnx"),
                          calibration_frames, "minmax", int8_scope)

    @export.command("quantize")
    def quantize_cmd(
        model: Path = typer.Argument(..., help="A float32 DeformNet ONNX file."),
        output: Path = typer.Option(..., "--output", "-o", help="The int8 ONNX file to write."),
        frames: int = typer.Option(
            16, "--calibration-frames", help="Synthetic frames that calibrate the ranges."),
        method: str = typer.Option(
            "minmax", "--calibration", help="Range calibration: minmax, percentile, entropy."),
        int8_scope: str = typer.Option("backbone", "--int8-scope", help=_SCOPE_HELP),
    ) -> None:
        """Quantise a DeformNet file to int8, calibrated on synthetic frames (no PyTorch).

        onnxruntime static quantisation (QDQ). Not a default: check its answers with bench.
        """
        console = stderr_console()
        with user_errors(console):
            _quantize(console, model, output, frames, method, int8_scope)

    @export.command("maskrcnn")
    def maskrcnn(
        weights: Path = typer.Argument(..., help="torchvision Mask R-CNN checkpoint (.pth)."),
        output: Path = typer.Option(..., "--output", "-o", help="The ONNX file to write."),
        num_classes: int | None = typer.Option(
            None, "--num-classes", help="Classes incl. background (7 for the six categories)."),
        coco: bool = typer.Option(
            False, "--coco", help="COCO-trained model: bottle, bowl, cup (as mug), laptop."),
        min_size: int = typer.Option(800, "--min-size", help="Internal resize, shorter side, px."),
        max_size: int = typer.Option(1333, "--max-size", help="Internal resize, longer side, px."),
    ) -> None:
        """Export a torchvision Mask R-CNN (v1 or v2) as an spdpose segmenter and verify it."""
        console = stderr_console()
        with user_errors(console):
            from spdpose.train import require_torch

            require_torch()
            from spdpose.train.maskrcnn import export_maskrcnn

            rep = export_maskrcnn(weights, output, coco=coco, num_classes=num_classes,
                                  min_size=min_size, max_size=max_size)
            cats = ", ".join(f"{k}->{v}" for k, v in rep.label_map.items())
            console.print(f"wrote {rep.path} ({rep.variant}, {rep.num_classes} classes; labels "
                          f"{cats}); verification on {rep.n_detections} detections, PyTorch vs "
                          f"onnxruntime: {rep.differences}", markup=False)

