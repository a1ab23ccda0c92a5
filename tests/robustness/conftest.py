"""Fixtures and checks shared by the robustness tests (issue 9)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

FRAME_KEYS = ("rgb", "depth", "mask", "coord", "meta", "intrinsics")


@pytest.fixture()
def frame(box_scene, tmp_path) -> dict[str, Path]:
    """A private copy of the box scene (640x480, four boxes) that a case may damage."""
    folder = tmp_path / "in"
    folder.mkdir()
    for key in FRAME_KEYS:
        shutil.copy(box_scene[key], folder / box_scene[key].name)
    return {k: folder / box_scene[k].name for k in FRAME_KEYS}


def error_line(res) -> str:
    """The one ``error:`` line of a refused run; fails unless it is exactly one line."""
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error: ")]
    assert len(errors) == 1, res.stderr
    assert "Traceback" not in res.stderr, res.stderr
    return errors[0]


def assert_refused(res, culprit: str | Path, problem: str, out: Path | None = None,
                   keep: frozenset[str] = frozenset()) -> str:
    """Exit code 2, one line ``error: CULPRIT: PROBLEM...`` (``problem`` is the message or its
    start), nothing on stdout, and nothing written to ``out`` (except files named in ``keep``,
    which were there before).
    """
    assert res.exit_code == 2, (res.exit_code, res.stdout, res.stderr)
    line = error_line(res)
    assert line.startswith(f"error: {culprit}: {problem}"), line
    assert res.stdout == ""
    if out is not None:
        left = {p.name for p in out.iterdir()} - keep if out.is_dir() else set()
        assert not left, f"partial output left in {out}: {sorted(left)}"
    return line


def no_partial_files(folder: Path) -> list[str]:
    """Staged files (``.NAME.XXXX.part``) left anywhere under ``folder``."""
    return sorted(str(p) for p in folder.rglob("*.part"))
