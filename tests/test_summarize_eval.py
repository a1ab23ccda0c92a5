"""benchmarks/summarize_eval.py: the mean of the six mAP columns and its change, by hand."""

import importlib.util
import json
from pathlib import Path

from spdpose.evaluation.report import COLUMNS

_SPEC = importlib.util.spec_from_file_location(
    "summarize_eval", Path(__file__).parents[1] / "benchmarks" / "summarize_eval.py")
summarize_eval = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(summarize_eval)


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
    assert summarize_eval.main([str(a), str(b), str(c), "--no-errors"]) == 0
    rows = [line.split(" | ") for line in capsys.readouterr().out.splitlines()[2:]]
    # (60+30+20+20+40+50)/6 = 36.7; b: +9 points over six columns = +1.5; 3D25 is left out.
    assert [r[:3] + r[-2:] for r in rows] == [
        ["| a", "gt_masks", "fixed", "36.7", " |"], ["| b", "gt_masks", "fixed", "38.2", "+1.5 |"],
        ["| c", "gt_masks", "fixed", "-", " |"],
        ["| a", "gt_masks", "legacy", "40.0", " |"], ["| b", "gt_masks", "legacy", "39.0", "-1.0 |"],
        ["| c", "gt_masks", "legacy", "39.0", "-1.0 |"]]


def test_a_folder_without_results_is_refused(tmp_path, capsys):
    assert summarize_eval.main([str(tmp_path)]) == 2
    assert str(tmp_path) in capsys.readouterr().err
