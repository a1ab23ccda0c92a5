"""Run the spdpose CLI in-process and capture stdout, stderr and the exit code."""

from __future__ import annotations

from typer.testing import CliRunner

from spdpose.cli import build_app


def run_cli(*args: str):
    """Invoke ``spdpose ARGS``; returns click's Result (exit_code, stdout, stderr)."""
    return CliRunner().invoke(build_app(), [str(a) for a in args], catch_exceptions=False)
