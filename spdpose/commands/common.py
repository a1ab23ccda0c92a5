"""Helpers shared by the command modules: error reporting and the stderr console."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import typer
from rich.console import Console
from rich.text import Text

from spdpose.errors import SpdposeError


def stderr_console(quiet: bool = False) -> Console:
    """A Rich console on stderr (stdout is reserved for machine-readable output)."""
    return Console(stderr=True, quiet=quiet, highlight=False)


@contextlib.contextmanager
def user_errors(console: Console) -> Iterator[None]:
    """Turn the project's documented errors into one line on stderr and exit code 2."""
    try:
        yield
    except SpdposeError as err:
        console.print(Text.assemble(("error: ", "bold red"), str(err)), soft_wrap=True)
        raise typer.Exit(2) from None
