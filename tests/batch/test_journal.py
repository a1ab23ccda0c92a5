"""The journal files: torn-line repair, refusal without --resume, reconciliation on skip."""

import json

import pytest

from spdpose.batch.journal import Journal, remove_partial_files, repair_jsonl
from spdpose.batch.types import FrameOutcome, FrameTask
from spdpose.errors import InputError


def test_repair_drops_a_torn_tail_and_bad_lines(tmp_path):
    path = tmp_path / "r.jsonl"
    path.write_bytes(b'{"a":1}\n[1]\n{"b":2}\n{"c":')
    assert repair_jsonl(path) == 2
    assert path.read_bytes() == b'{"a":1}\n{"b":2}\n'
    assert repair_jsonl(path) == 0
    assert repair_jsonl(tmp_path / "absent.jsonl") == 0


def test_partial_files_are_removed(tmp_path):
    (tmp_path / "s").mkdir()
    (tmp_path / "s/.0000.json.abc.part").write_text("x")
    (tmp_path / "0000.json").write_text("{}")
    assert remove_partial_files(tmp_path) == 1
    assert [p.name for p in tmp_path.rglob("*") if p.is_file()] == ["0000.json"]


def _task(i: int) -> FrameTask:
    return FrameTask(i, f"in/{i:04d}_color.png", f"in/{i:04d}_depth.png", f"{i:04d}.json", "nocs")


def _doc(i: int) -> dict:
    return {"frame": f"{i:04d}", "inputs": {"rgb": f"in/{i:04d}_color.png"}}


def test_journal_lines_and_resume_reconciliation(tmp_path):
    journal = Journal(tmp_path)
    ok = FrameOutcome(0, "in/0000_color.png", "d", "0000.json", line=json.dumps(_doc(0)))
    journal.record(ok)
    journal.record(FrameOutcome.failure(_task(1), "in/0001_color.png: broken"))
    journal.close()
    assert (tmp_path / "results.jsonl").read_text().count("\n") == 1
    err = json.loads((tmp_path / "errors.jsonl").read_text())
    assert err["path"] == "in/0001_color.png" and err["message"].endswith("broken")
    with pytest.raises(InputError, match="--resume"):
        Journal(tmp_path)

    # frame 0 journalled, frame 2 renamed into place but killed before its line was written
    (tmp_path / "0000.json").write_text(json.dumps(_doc(0)))
    (tmp_path / "0002.json").write_text(json.dumps(_doc(2)))
    with open(tmp_path / "results.jsonl", "a") as fh:
        fh.write('{"frame": "00')  # torn
    journal = Journal(tmp_path, resume=True)
    assert journal.repaired == 1
    assert journal.is_complete(_task(0)) and journal.is_complete(_task(2))
    assert not journal.is_complete(_task(1))
    journal.skip(_task(0))
    journal.skip(_task(2))
    journal.skip(_task(2))
    journal.close()
    lines = [json.loads(x) for x in (tmp_path / "results.jsonl").read_text().splitlines()]
    assert [d["frame"] for d in lines] == ["0000", "0002"]
    assert (tmp_path / "errors.jsonl").read_text() == ""  # failed frames are redone and re-recorded


def test_output_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        Journal(tmp_path / "f")


def _ok(i: int, **extra) -> FrameOutcome:
    return FrameOutcome(i, f"in/{i:04d}_color.png", "d", f"{i:04d}.json",
                        line=json.dumps({**_doc(i), **extra}))


def test_a_redone_frame_keeps_only_its_newest_line(tmp_path):
    """Frames 0-2 journalled; the JSON of 0 and 1 deleted by hand; on resume 0 succeeds again
    and 1 fails: 0 has its new line only, 1 no results line (its errors line instead).
    """
    journal = Journal(tmp_path)
    for i in range(3):
        journal.record(_ok(i, run=1))
    journal.close()
    (tmp_path / "0002.json").write_text(json.dumps({**_doc(2), "run": 1}))
    journal = Journal(tmp_path, resume=True)
    assert not journal.is_complete(_task(0)) and not journal.is_complete(_task(1))
    journal.skip(_task(2))
    journal.record(_ok(0, run=2))
    journal.record(FrameOutcome.failure(_task(1), "in/0001_color.png: broken now"))
    journal.close()
    assert journal.rerun == ["in/0000_color.png", "in/0001_color.png"]
    lines = [json.loads(x) for x in (tmp_path / "results.jsonl").read_text().splitlines()]
    assert [(d["frame"], d["run"]) for d in lines] == [("0002", 1), ("0000", 2)]
    errors = [json.loads(x) for x in (tmp_path / "errors.jsonl").read_text().splitlines()]
    assert [e["path"] for e in errors] == ["in/0001_color.png"]


def test_resume_removes_duplicates_an_interrupted_run_left(tmp_path):
    """Killed after a re-done frame's new line, before the old one was dropped."""
    (tmp_path / "results.jsonl").write_text("".join(json.dumps({**_doc(i), "run": r}) + "\n"
                                                    for i, r in ((0, 1), (1, 1), (0, 2))))
    journal = Journal(tmp_path, resume=True)
    journal.close()
    assert journal.repaired == 1 and journal.rerun == []
    lines = [json.loads(x) for x in (tmp_path / "results.jsonl").read_text().splitlines()]
    assert [(d["frame"], d["run"]) for d in lines] == [("0001", 1), ("0000", 2)]
