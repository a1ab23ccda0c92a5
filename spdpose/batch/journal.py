"""The journal files of a batch output folder: ``results.jsonl`` and ``errors.jsonl``.

- ``results.jsonl``: one compact frame document per line, appended by the main process in
  completion order, after the frame's files were renamed into place (flushed at once, fsynced
  every few lines and at the end).
- ``errors.jsonl``: one ``{path, depth, output, message, kind}`` line per failed frame of the
  latest run.

A frame is *complete* when its JSON file exists (it is renamed into place last). ``--resume``
repairs a torn last line of either file, skips complete frames (adding the ``results.jsonl``
line of one that was renamed but not journalled before a kill), and re-does every other frame,
failed ones included: their errors are recorded afresh. A journalled frame whose JSON was
deleted is re-done too; when the run ends, ``results.jsonl`` keeps only its newest line (none
when it failed this time), so every frame has exactly one line in one of the two files.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from spdpose.batch.types import FrameOutcome, FrameTask
from spdpose.errors import InputError

RESULTS = "results.jsonl"
ERRORS = "errors.jsonl"
#: fsync the journal after this many lines or seconds, whichever comes first.
FSYNC_LINES = 8
FSYNC_SECONDS = 1.0

def document_line(document: dict) -> str:
    """A frame document as one compact JSON line (no newline), as in ``results.jsonl``."""
    return json.dumps(document, separators=(",", ":"), allow_nan=False)



def repair_jsonl(path: Path) -> int:
    """Drop a torn tail (and any line that is not a JSON object) from a JSON Lines file.

    Returns:
        The number of lines dropped (0 when the file was intact or absent).
    """
    if not path.is_file():
        return 0
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    dropped = 1 if end < len(data) else 0
    good: list[bytes] = []
    for raw in data[:end].splitlines():
        try:
            if isinstance(json.loads(raw), dict):
                good.append(raw)
                continue
        except (json.JSONDecodeError, UnicodeDecodeError, RecursionError):
            pass
        dropped += 1
    if dropped:
        _replace_lines(path, good, "repair")
    return dropped


def _replace_lines(path: Path, lines: list[bytes], tag: str) -> None:
    """Replace a journal file whole with these lines (written beside it, fsynced, renamed)."""
    tmp = path.with_name(f".{path.name}.{tag}")
    with open(tmp, "wb") as fh:
        fh.write(b"".join(line + b"\n" for line in lines))
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _frame_key(raw: bytes | str) -> str | None:
    """The frame a ``results.jsonl`` line belongs to: its document's ``inputs.rgb``."""
    inputs = json.loads(raw).get("inputs")
    rgb = inputs.get("rgb") if isinstance(inputs, dict) else None
    return rgb if isinstance(rgb, str) else None


def keep_newest_lines(path: Path, drop: frozenset[str] = frozenset()) -> int:
    """Rewrite a ``results.jsonl`` with one line per frame, its last (newest), and none for the
    frames in ``drop``; lines of no frame are kept. The file is replaced whole (fsynced).

    Returns:
        The number of lines removed (0: the file was left as it was).
    """
    if not path.is_file():
        return 0
    lines = path.read_bytes().splitlines()
    keys = [_frame_key(raw) for raw in lines]
    last = {key: i for i, key in enumerate(keys) if key is not None}
    good = [raw for i, (raw, key) in enumerate(zip(lines, keys, strict=True))
            if key is None or (last[key] == i and key not in drop)]
    if len(good) == len(lines):
        return 0
    _replace_lines(path, good, "compact")
    return len(lines) - len(good)


def remove_partial_files(out_dir: Path) -> int:
    """Delete the temporary ``.<name>.*.part`` files a killed run left behind.

    Returns:
        How many were removed.
    """
    count = 0
    for dirpath, _, filenames in os.walk(out_dir):
        for name in filenames:
            if name.startswith(".") and name.endswith(".part"):
                Path(dirpath, name).unlink(missing_ok=True)
                count += 1
    return count


class _Appender:
    """An append-only JSON Lines file: one write per line, flushed, fsynced in small groups."""

    def __init__(self, path: Path, mode: str):
        self.path = path
        self.fh = open(path, mode, encoding="utf-8")  # noqa: SIM115 - closed by close()
        self.unsynced = 0
        self.last_sync = time.monotonic()

    def append(self, line: str) -> None:
        try:
            self.fh.write(line + "\n")
            self.fh.flush()
            self.unsynced += 1
            if self.unsynced >= FSYNC_LINES or time.monotonic() - self.last_sync >= FSYNC_SECONDS:
                self.sync()
        except OSError as err:  # a full disk stops the batch; --resume continues it
            raise InputError(self.path, f"cannot append to the journal ({err.strerror or err})") from None

    def sync(self) -> None:
        if self.unsynced:
            os.fsync(self.fh.fileno())
            self.unsynced = 0
        self.last_sync = time.monotonic()

    def close(self) -> None:
        if not self.fh.closed:
            self.sync()
            self.fh.close()


class Journal:
    """The journal of one batch output folder (see the module docstring).

    Args:
        out_dir: the output folder (created when missing).
        resume: continue an earlier batch in this folder; without it, a folder that already
            holds a non-empty ``results.jsonl`` is refused.

    Attributes:
        repaired: lines dropped from torn journal files on resume (and duplicate lines of a
            frame that an interrupted run left).
        partial_removed: temporary files of a killed run that were removed.
        rerun: inputs of frames that were journalled before but re-done in this run (their
            JSON was missing), in the order they finished.
    """

    def __init__(self, out_dir: str | Path, *, resume: bool = False):
        self.out_dir = Path(out_dir)
        if self.out_dir.exists() and not self.out_dir.is_dir():
            raise InputError(self.out_dir, "output path exists and is not a folder")
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise InputError(self.out_dir, f"cannot create the output folder ({err.strerror})") from None
        results = self.out_dir / RESULTS
        if not resume and results.is_file() and results.stat().st_size > 0:
            raise InputError(results, "holds the results of an earlier batch: pass --resume to "
                             "continue it, or write to another folder")
        self.repaired = 0
        self.partial_removed = 0
        self._journalled: set[str] = set()
        self.rerun: list[str] = []
        self._rerun_failed: set[str] = set()
        if resume:
            self.repaired = (repair_jsonl(results) + repair_jsonl(self.out_dir / ERRORS)
                             + keep_newest_lines(results))
            self.partial_removed = remove_partial_files(self.out_dir)
            self._journalled = self._journalled_inputs(results)
        try:
            self._results = _Appender(results, "a")
            self._errors = _Appender(self.out_dir / ERRORS, "w")
        except OSError as err:
            raise InputError(self.out_dir, f"cannot write the journal ({err.strerror})") from None

    @staticmethod
    def _journalled_inputs(results: Path) -> set[str]:
        found: set[str] = set()
        if results.is_file():
            with open(results, encoding="utf-8") as fh:
                for line in fh:
                    rgb = _frame_key(line)
                    if rgb is not None:
                        found.add(rgb)
        return found

    def is_complete(self, task: FrameTask) -> bool:
        """Whether the frame's JSON exists (written last, so all of its files are complete)."""
        return (self.out_dir / task.output).is_file()

    def skip(self, task: FrameTask) -> None:
        """Account for a complete frame that is skipped: journal its document when a kill came
        between its rename and its ``results.jsonl`` line.
        """
        if task.rgb in self._journalled:
            return
        path = self.out_dir / task.output
        try:
            document = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError, UnicodeDecodeError, RecursionError):
            return  # not ours to judge; the frame's JSON is renamed into place whole
        rgb = document.get("inputs", {}).get("rgb")
        if rgb in self._journalled:
            return

        self._results.append(document_line(document))
        self._journalled.add(rgb)

    def record(self, outcome: FrameOutcome) -> None:
        """Append a finished frame to ``results.jsonl`` or ``errors.jsonl``."""
        if outcome.rgb in self._journalled:  # its old line goes when the run ends (close)
            self.rerun.append(outcome.rgb)
            if not outcome.ok:
                self._rerun_failed.add(outcome.rgb)
        if outcome.ok:
            assert outcome.line is not None
            self._results.append(outcome.line)
        else:
            self._errors.append(json.dumps(outcome.error_record(), separators=(",", ":")))

    def close(self) -> None:
        """Flush and fsync both files; drop the older lines of re-done frames."""
        self._results.close()
        self._errors.close()
        if self.rerun:
            keep_newest_lines(self._results.path, frozenset(self._rerun_failed))
