"""``spdpose models``: list the bundled models, or describe one model file."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from spdpose.commands.common import stderr_console, user_errors
from spdpose.models import bundled_models
from spdpose.models.info import inspect_model


def _list_table(infos: list) -> Table:
    """One row per model, in 80 columns: what tells the files apart (kind, size, cost). The
    categories go into the title where all share them, the file's own name shows only where it
    differs from the file name, and the input sizes and opset are left to ``models FILE``.
    """
    categories = {tuple(i.categories) for i in infos}
    title = "bundled models"
    if len(categories) == 1:
        title += f" ({', '.join(infos[0].categories)})"
    table = Table(title=title, caption="spdpose models FILE: its sizes, opset and training; "
                  "--json: all")
    table.add_column("file", no_wrap=True)
    table.add_column("kind", no_wrap=True)
    names = any(i.name != i.path.stem for i in infos)
    if names:
        table.add_column("name")
    if len(categories) > 1:
        table.add_column("categories")
    table.add_column("params", justify="right", no_wrap=True)
    table.add_column("GFLOP", no_wrap=True)
    for i in infos:
        gflop = "-" if i.gflop is None else f"{i.gflop:.2f}"
        gflop += f" per {i.gflop_unit}"
        row = [i.path.name, i.kind]
        row += [i.name] if names else []
        row += [", ".join(i.categories)] if len(categories) > 1 else []
        table.add_row(*row, f"{i.n_params / 1e6:.2f} M", gflop)
    return table


def register(app: typer.Typer) -> None:
    """Add the ``models`` command to the application."""

    @app.command("models")
    def models(
        model: Path | None = typer.Argument(None, help="An ONNX model file to describe."),
        as_json: bool = typer.Option(False, "--json", help="Print JSON on stdout."),
    ) -> None:
        """List the bundled models, or describe one model file (kind, categories, sizes, GFLOP)."""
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
                trained = i.training_summary()
                table = Table(title=str(i.path), show_header=False)
                table.add_column("field", style="bold")
                table.add_column("value")
                for key, value in (
                    ("kind", i.kind), ("name", i.name), ("categories", ", ".join(i.categories)),
                    *((k, str(v)) for k, v in i.sizes.items()), ("opset", str(i.opset)),
                    ("parameters", f"{i.n_params:,}"),
                    ("GFLOP per 640x480 frame" if i.gflop_unit == "frame"
                     else "GFLOP per instance", "-" if i.gflop is None else f"{i.gflop:.2f}"),
                    *((("trained", trained),) if trained else ()),
                ):
                    table.add_row(key, value)
                Console().print(table)  # the answer itself: stdout
                return
            Console().print(_list_table(infos))
