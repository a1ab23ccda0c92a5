"""The ``spdpose`` command line: a thin Typer layer over the library.

Each sub-command lives in ``spdpose/commands/<name>.py`` and exposes ``register(app)``; this module
only assembles them and maps the project's errors to exit codes (2: bad usage or input).
"""

from __future__ import annotations

import sys

import typer

from spdpose import __version__
from spdpose.commands import batch, bench, evaluate, export, models, predict, synth, train


def _version(value: bool) -> None:
    if value:
        typer.echo(f"spdpose {__version__}")
        raise typer.Exit()


def build_app() -> typer.Typer:
    """Assemble the Typer application from the command modules."""
    app = typer.Typer(
        name="spdpose",
        help="Category-level 6D pose, size and shape from RGB-D (Shape Prior Deformation).",
        no_args_is_help=True,
        add_completion=False,
        pretty_exceptions_enable=False,
    )

    @app.callback()
    def _root(
        version: bool = typer.Option(
            False, "--version", callback=_version, is_eager=True, help="Print the version."
        ),
    ) -> None:
        """Category-level 6D pose, size and shape from RGB-D (Shape Prior Deformation)."""

    for module in (predict, batch, evaluate, synth, export, models, train, bench):
        module.register(app)
    return app


def main(argv: list[str] | None = None) -> None:
    """Console entry point."""
    app = build_app()
    app(args=argv if argv is not None else sys.argv[1:], prog_name="spdpose")
