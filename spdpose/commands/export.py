"""``spdpose export``: turn checkpoints into self-describing ONNX model files."""

from __future__ import annotations

from pathlib import Path

import typer

from spdpose.commands.common import stderr_console, user_errors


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
    ) -> None:
        """Export a DeformNet checkpoint (official or spdpose's) with its priors, then verify
        that onnxruntime matches PyTorch within 1e-4.
        """
        console = stderr_console()
        with user_errors(console):
            from spdpose.train import require_torch

            require_torch()
            from spdpose.train.export import VERIFY_TOLERANCE, export_checkpoint

            cats = [c.strip() for c in categories.split(",")] if categories else None
            report = export_checkpoint(checkpoint, priors, output, categories=cats, name=name,
                                       select_rows=select_rows)
            console.print(
                f"wrote {report.path} ({report.n_params / 1e6:.2f} M parameters); "
                f"max |PyTorch - onnxruntime|: assignment {report.max_abs_diff_assign:.2e}, "
                f"deformation {report.max_abs_diff_deltas:.2e} (limit {VERIFY_TOLERANCE:g})",
                markup=False)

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

