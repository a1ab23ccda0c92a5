"""Every bad input of the catalogue: exit code 2, one line naming the file and the problem,
nothing on stdout, no output file; and the docs table lists every case."""

from __future__ import annotations

from pathlib import Path

import pytest

from ..cli_runner import run_cli
from .bad_inputs import CASES
from .conftest import assert_refused

DOCS = Path(__file__).resolve().parents[2] / "docs" / "robustness.md"


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input(frame, tmp_path, name):
    bad = CASES[name][1](frame, tmp_path)
    out = bad.out if bad.out is not None else tmp_path / "out"
    before = {p.name for p in out.iterdir()} if out.is_dir() else set()
    args = bad.args if bad.args is not None else [frame["rgb"], frame["depth"], "--nocs-map",
                                                   frame["coord"]]
    res = run_cli("predict", *args, *bad.extra, "-o", out)
    line = assert_refused(res, bad.culprit, bad.problem, out if out.is_dir() else None,
                          keep=frozenset(before))
    if bad.out is None:
        assert not out.exists()
    assert not (tmp_path / "pwned").exists()  # the pickle case must not have run its command
    # the docs table shows this very line, the file's folder left out
    shown = line.replace(f"{frame['rgb'].parent}/", "").replace(f"{tmp_path}/", "")
    row = _docs_rows()[name]
    assert f"`{shown.replace('|', chr(92) + '|')}`" in row and "| 2 |" in row, (shown, row)


def _docs_rows() -> dict[str, str]:
    """Rows of the catalogue table in the docs (its section, up to the next heading), by case
    name."""
    page = DOCS.read_text(encoding="utf-8")
    section = page.split("## Catalogue of bad inputs", 1)[1].split("\n#", 1)[0]
    rows = {}
    for text in section.splitlines():
        if text.startswith("| ") and "| `error: " in text:
            rows[text.split(" | ", 1)[0][2:]] = text
    return rows


def test_catalogue_size_and_docs_table():
    assert len(CASES) >= 30
    rows = _docs_rows()
    missing = [name for name in CASES if name not in rows]
    assert not missing, f"docs/robustness.md lacks rows for {missing}"
    stale = sorted(set(rows) - set(CASES))
    assert not stale, f"docs/robustness.md has rows of no case: {stale}"
