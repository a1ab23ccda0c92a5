"""spdpose.evaluation.summary: the mean of the six mAP columns and its change, by hand."""

import json
from pathlib import Path

import pytest

from spdpose.errors import InputError
from spdpose.evaluation import summary as summarize_eval
from spdpose.evaluation.report import COLUMNS


def _folder(path: Path, fixed: list[float | None], legacy: list[float]) -> Path:
    path.mkdir()
    for iou, values in (("fixed", fixed), ("legacy", legacy)):
        doc = {"mAP": {"3D25": 99.0, **dict(zip(summarize_eval.KEYS, values, strict=True))}}
        (path / f"gt_masks_{iou}.json").write_text(json.dumps(doc))
    return path


def test_the_six_columns_are_the_reports_without_3d25():
    assert summarize_eval.KEYS == tuple(c for c in COLUMNS if c != "3D25")


def test_means_and_their_change_from_the_first_folder(tmp_path, capsys):
    a = _folder(tmp_path / "a", [60, 30, 20, 20, 40, 50], [70, 40, 20, 20, 40, 50])
    b = _folder(tmp_path / "b", [66, 30, 23, 20, 40, 50], [70, 40, 20, 20, 40, 44])
    c = _folder(tmp_path / "c", [66, None, 23, 20, 40, 50], [70, 40, 20, 20, 40, 44])
    text = summarize_eval.summary_tables([a, b, c], errors=False)
    rows = [line.split(" | ") for line in text.splitlines()[2:]]
    # (60+30+20+20+40+50)/6 = 36.7; b: +9 points over six columns = +1.5; 3D25 is left out.
    assert [r[:3] + r[-2:] for r in rows] == [
        ["| a", "gt_masks", "fixed", "36.7", " |"], ["| b", "gt_masks", "fixed", "38.2", "+1.5 |"],
        ["| c", "gt_masks", "fixed", "-", " |"],
        ["| a", "gt_masks", "legacy", "40.0", " |"], ["| b", "gt_masks", "legacy", "39.0", "-1.0 |"],
        ["| c", "gt_masks", "legacy", "39.0", "-1.0 |"]]


def test_a_folder_without_results_is_refused(tmp_path):
    with pytest.raises(InputError, match="no <run>_fixed.json") as err:
        summarize_eval.summary_tables([tmp_path])
    assert str(tmp_path) in str(err.value)
