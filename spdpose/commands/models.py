"""``spdpose models``: list the bundled models, or describe one model file."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from spdpose.commands.common import stderr_console, user_errors


def register(app: typer.Typer) -> None:
    """Add the ``models`` command to the application."""

    @app.command("models")
    def models(
        model: Path | None = typer.Argument(None, help="An ONNX model file to describe."),
        as_json: bool = typer.Option(False, "--json", help="Print JSON on stdout."),
    ) -> None:
        """List the bundled models, or describe one model file (kind, categories, sizes, GFLOP)."""
        from spdpose.model_info import inspect_model
        from spdpose.models import bundled_models

        console = stderr_console()
        with user_errors(console):
            paths = [model] if model is not None else bundled_models()
            infos = [inspect_model(p) for p in paths]
            if as_json:
                sys.stdout.write(json.dumps([i.to_dict() for i in infos], indent=2) + "\n")
                return
            if not infos:
                console.print("no bundled models in this installation; pass a model file, or "
                              "see models/README.md for how to make one", markup=False)
                return
            if model is not None:
                i = infos[0]
                table = Table(title=str(i.path), show_header=False)
                table.add_column("field", style="bold")
                table.add_column("value")
                for key, value in (
                    ("kind", i.kind), ("name", i.name), ("categories", ", ".join(i.categories)),
                    *((k, str(v)) for k, v in i.sizes.items()), ("opset", str(i.opset)),
                    ("parameters", f"{i.n_params:,}"),
                    ("GFLOP per 640x480 frame" if i.kind == "segmenter-rgbd"
                     else "GFLOP per instance", "-" if i.gflop is None else f"{i.gflop:.2f}"),
                ):
                    table.add_row(key, value)
                Console().print(table)  # the answer itself: stdout
                return
            table = Table(title="bundled models")
            for col in ("file", "kind", "name", "categories", "sizes", "opset", "params (M)",
                        "GFLOP (instance / frame)"):
                table.add_column(col)
            for i in infos:
                sizes = ", ".join(f"{k}={v}" for k, v in i.sizes.items())
                gflop = "-" if i.gflop is None else f"{i.gflop:.2f}"
                table.add_row(i.path.name, i.kind, i.name, ", ".join(i.categories), sizes,
                              str(i.opset), f"{i.n_params / 1e6:.2f}", gflop)
            Console().print(table)
