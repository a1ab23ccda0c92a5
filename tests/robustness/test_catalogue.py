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
    assert_refused(res, bad.culprit, bad.problem, out if out.is_dir() else None,
                   keep=frozenset(before))
    if bad.out is None:
        assert not out.exists()
    assert not (tmp_path / "pwned").exists()  # the pickle case must not have run its command


def test_catalogue_size_and_docs_table():
    assert len(CASES) >= 30
    table = DOCS.read_text(encoding="utf-8")
    missing = [name for name in CASES if f"| {name} |" not in table]
    assert not missing, f"docs/robustness.md lacks rows for {missing}"
