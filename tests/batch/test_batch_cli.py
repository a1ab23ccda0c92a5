"""``spdpose batch`` end to end: bad frames, byte identity with predict, workers, resume,
stdin and stdout."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest

from spdpose.io.results import frame_schema

from ..cli_runner import run_cli

SPDPOSE = [sys.executable, "-m", "spdpose"]


def corrupt(folder: Path) -> dict[str, str]:
    """Break three frames; returns their colour file names and the expected cause."""
    png = (folder / "0004_color.png").read_bytes()
    (folder / "0004_color.png").write_bytes(png[: len(png) // 3])
    cv2.imwrite(str(folder / "0009_depth.png"), np.full((240, 320), 800, np.uint16))
    (folder / "0015_depth.png").unlink()
    return {"0004_color.png": "not a readable colour image",
            "0009_color.png": "depth is 320x240 but the colour image",
            "0015_color.png": "depth image file not found"}


def lines(path: Path) -> list[dict]:
    return [json.loads(x) for x in path.read_text().splitlines()]


@pytest.fixture(scope="module")
def corrupted_run(source_frames, tiny_model, tmp_path_factory):
    from .conftest import make_folder

    base = tmp_path_factory.mktemp("corrupted")
    folder = make_folder(source_frames, base / "in", 20)
    causes = corrupt(folder)
    res = run_cli("batch", folder, "-o", base / "out", "-m", tiny_model, "--no-timings")
    return base, folder, causes, res


def test_bad_frames_are_recorded_and_the_rest_written(corrupted_run):
    base, folder, causes, res = corrupted_run
    assert res.exit_code == 1, res.stderr
    out = base / "out"
    results = lines(out / "results.jsonl")
    assert len(results) == 17 and len({d["inputs"]["rgb"] for d in results}) == 17
    assert len(list(out.glob("*.json"))) == 17
    errors = lines(out / "errors.jsonl")
    assert sorted(Path(e["path"]).name for e in errors) == sorted(causes)
    for e in errors:
        assert causes[Path(e["path"]).name] in e["message"], e
    schema = frame_schema()
    for doc in results:
        jsonschema.validate(doc, schema)
        assert json.loads((out / f"{doc['frame']}.json").read_text()) == doc
    assert "found 20 frame(s)" in res.stderr and "frames failed" in res.stderr
    assert list(out.glob("*.ply")) and not list(out.glob(".*.part"))


def test_two_workers_and_predict_give_the_same_bytes(corrupted_run, tiny_model):
    base, folder, causes, _ = corrupted_run
    res = run_cli("batch", folder, "-o", base / "out2", "-m", tiny_model, "--no-timings", "-j", "2")
    assert res.exit_code == 1, res.stderr
    one, two = base / "out", base / "out2"
    names = sorted(p.name for p in one.iterdir() if p.suffix in (".json", ".ply"))
    assert names == sorted(p.name for p in two.iterdir() if p.suffix in (".json", ".ply"))
    for name in names:
        assert (one / name).read_bytes() == (two / name).read_bytes(), name
    assert sorted(e["message"] for e in lines(two / "errors.jsonl")) == \
        sorted(e["message"] for e in lines(one / "errors.jsonl"))
    for stem in ("0001", "0011"):
        pred = base / f"pred{stem}"
        res = run_cli("predict", folder / f"{stem}_color.png", folder / f"{stem}_depth.png",
                      "-m", tiny_model, "-o", pred, "--no-timings", "-q")
        assert res.exit_code == 0, res.stderr
        assert (pred / f"{stem}.json").read_bytes() == (one / f"{stem}.json").read_bytes()


def test_resume_skips_complete_frames_and_redoes_failed_ones(corrupted_run, tiny_model,
                                                             source_frames, tmp_path):
    base, folder, _, _ = corrupted_run
    out = tmp_path / "out"
    shutil.copytree(base / "out", out)
    before = (out / "results.jsonl").read_bytes()
    res = run_cli("batch", folder, "-o", out, "-m", tiny_model, "--no-timings")
    assert res.exit_code == 2 and "--resume" in res.stderr
    fixed = tmp_path / "in"
    shutil.copytree(folder, fixed)
    shutil.copy(source_frames / "0000_depth.png", fixed / "0015_depth.png")  # 15 % 3 == 0
    res = run_cli("batch", fixed, "-o", out, "-m", tiny_model, "--no-timings", "--resume")
    assert res.exit_code == 1, res.stderr
    after = (out / "results.jsonl").read_bytes()
    assert after.startswith(before)
    # the skipped frames were found complete by name; only 0015 is new
    assert [d["frame"] for d in lines(out / "results.jsonl")][17:] == ["0015"]
    assert sorted(Path(e["path"]).name for e in lines(out / "errors.jsonl")) == \
        ["0004_color.png", "0009_color.png"]


def test_resume_after_a_json_was_deleted_keeps_one_line_per_frame(frames, tmp_path):
    folder = frames(tmp_path / "in", 3)
    out = tmp_path / "out"
    args = ["batch", folder, "-o", out, "--nocs-maps", "--no-timings"]
    assert run_cli(*args).exit_code == 0
    first = lines(out / "results.jsonl")
    assert sorted(d["frame"] for d in first) == ["0000", "0001", "0002"]
    (out / "0001.json").unlink()  # by hand
    res = run_cli(*args, "--resume", "--seed", "7")  # another seed: a different document
    assert res.exit_code == 0, res.stderr
    assert ("resume: re-did 1 journalled frame(s) whose JSON was missing (0001_color.png); "
            "results.jsonl keeps each one's newest line") in res.stderr.splitlines()
    after = lines(out / "results.jsonl")
    assert sorted(d["frame"] for d in after) == ["0000", "0001", "0002"]
    new = json.loads((out / "0001.json").read_text())
    assert new["seed"] == 7 and [d for d in after if d["frame"] == "0001"] == [new]
    assert [d for d in after if d["frame"] != "0001"] == [d for d in first if d["frame"] != "0001"]


def test_nocs_maps_all_engines_local_same_bytes(frames, tmp_path):
    folder = frames(tmp_path / "in", 2)
    args = ["--nocs-maps", "--no-timings", "--seed", "3", "--overlay"]
    assert run_cli("batch", folder, "-o", tmp_path / "a", *args).exit_code == 0
    assert run_cli("batch", folder, "-o", tmp_path / "b", *args, "-j", "2").exit_code == 0
    res = run_cli("predict", folder / "0001_color.png", folder / "0001_depth.png", "--nocs-map",
                  folder / "0001_coord.png", "-o", tmp_path / "p", "--no-timings", "--seed", "3",
                  "--overlay")
    assert res.exit_code == 0
    for name in ("0001.json", "0001_overlay.png"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "p" / name).read_bytes()
        assert (tmp_path / "b" / name).read_bytes() == (tmp_path / "p" / name).read_bytes()


def test_stdout_pipeline_prints_only_json_lines(frames, tiny_model, tmp_path):
    folder = frames(tmp_path / "in", 3)
    names = [str(folder / f"{i:04d}_color.png") for i in range(3)] + [str(tmp_path / "none_color.png")]
    cmd = f"printf '%s\\n' {' '.join(names)} | {' '.join(SPDPOSE)} batch - -o - -m {tiny_model}"
    proc = subprocess.run(cmd, shell=True, capture_output=True, text=True, timeout=60,
                          cwd=tmp_path)
    assert proc.returncode == 1, proc.stderr  # the last frame does not exist
    out = proc.stdout.splitlines()
    assert len(out) == 3
    assert sorted(json.loads(x)["frame"] for x in out) == ["0000", "0001", "0002"]
    assert "failed:" in proc.stderr and "none_color.png" in proc.stderr


def test_stdin_frames_start_before_stdin_closes(frames, tiny_model, tmp_path):
    folder = frames(tmp_path / "in", 2)
    proc = subprocess.Popen([*SPDPOSE, "batch", "-", "-o", "-", "-m", str(tiny_model), "-q"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
    try:
        proc.stdin.write(f"{folder}/0000_color.png\n")
        proc.stdin.flush()
        assert json.loads(proc.stdout.readline())["frame"] == "0000"  # stdin is still open
        proc.stdin.write(f"{folder}/0001_color.png {folder}/0001_depth.png\n")
        proc.stdin.close()
        assert json.loads(proc.stdout.readline())["frame"] == "0001"
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.parametrize("case", ["missing input", "output is a file", "resume to stdout",
                                  "model and nocs maps", "no model", "bad workers"])
def test_usage_errors_exit_2(case, frames, tiny_model, tmp_path, monkeypatch):
    if case == "no model":  # an installation without the bundled model files
        monkeypatch.setattr("spdpose.commands.common.default_deformnet", lambda: None)
    folder = frames(tmp_path / "in", 1)
    (tmp_path / "file").write_text("x")
    args = {
        "missing input": [tmp_path / "nope", "-o", tmp_path / "o", "--nocs-maps"],
        "output is a file": [folder, "-o", tmp_path / "file", "--nocs-maps"],
        "resume to stdout": [folder, "-o", "-", "--nocs-maps", "--resume"],
        "model and nocs maps": [folder, "-o", tmp_path / "o", "--nocs-maps", "-m", tiny_model],
        "no model": [folder, "-o", tmp_path / "o"],
        "bad workers": [folder, "-o", tmp_path / "o", "--nocs-maps", "-j", "0"],
    }[case]
    res = run_cli("batch", *args)
    assert res.exit_code == 2
    assert res.stderr.startswith("error: ") and res.stderr.count("\n") == 1


def test_frames_without_masks_go_to_the_default_detector(tmp_path, source_frames, tiny_model):
    top = tmp_path / "redwood"
    (top / "color").mkdir(parents=True)
    (top / "depth").mkdir()
    shutil.copy(source_frames / "0000_color.png", top / "color/000000.png")
    shutil.copy(source_frames / "0000_depth.png", top / "depth/000000.png")
    res = run_cli("batch", top, "-o", tmp_path / "o", "-m", tiny_model, "--camera", "real275")
    assert res.exit_code == 0, res.stderr
    (doc,) = lines(tmp_path / "o/results.jsonl")
    assert doc["inputs"]["segmenter"]["kind"] == "geometric"
    assert not (tmp_path / "o/errors.jsonl").exists() or not lines(tmp_path / "o/errors.jsonl")


def test_sigkill_then_resume_gives_every_frame_exactly_once(frames, tiny_model, tmp_path):
    n = 60
    folder = frames(tmp_path / "in", n)
    out = tmp_path / "out"
    cmd = [*SPDPOSE, "batch", str(folder), "-o", str(out), "-m", str(tiny_model), "-j", "2", "-q"]
    proc = subprocess.Popen(cmd, start_new_session=True, stderr=subprocess.DEVNULL)
    results = out / "results.jsonl"
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            if results.is_file() and results.read_bytes().count(b"\n") >= 8:
                break
            time.sleep(0.005)
    finally:
        os.killpg(proc.pid, 9)  # the batch and its workers, mid-run
        proc.wait(timeout=10)
    killed_at = results.read_bytes().count(b"\n")
    assert killed_at < n, "the batch finished before it could be killed"
    with open(results, "ab") as fh:
        fh.write(b'{"schema":"spdpose.frame/1","fra')  # a torn last line
    res = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    docs = lines(results)
    assert sorted(Path(d["inputs"]["rgb"]).name for d in docs) == \
        [f"{i:04d}_color.png" for i in range(n)]
    for i in range(n):
        doc = json.loads((out / f"{i:04d}.json").read_text())
        assert doc["frame"] == f"{i:04d}"
    assert not list(out.glob(".*.part"))
    assert (out / "errors.jsonl").read_text() == ""


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    if not path.is_file():
        pytest.skip("/proc/PID/task/PID/children is not available")
    return [int(x) for x in path.read_text().split()]


def test_a_worker_that_dies_is_replaced_and_its_frame_retried(frames, tiny_model, tmp_path):
    n = 40
    folder = frames(tmp_path / "in", n)
    out = tmp_path / "out"
    cmd = [*SPDPOSE, "batch", str(folder), "-o", str(out), "-m", str(tiny_model), "-j", "2", "-q"]
    proc = subprocess.Popen(cmd, start_new_session=True, stderr=subprocess.PIPE, text=True)
    results = out / "results.jsonl"
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            if results.is_file() and results.read_bytes().count(b"\n") >= 4:
                break
            time.sleep(0.005)
        workers = _workers(proc.pid)
        assert workers and proc.poll() is None, "the batch finished before a worker was killed"
        os.kill(workers[-1], 9)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, 9)
    done = sorted(Path(d["inputs"]["rgb"]).name for d in lines(results))
    assert done == [f"{i:04d}_color.png" for i in range(n)]  # the killed worker's frame was retried
    assert (out / "errors.jsonl").read_text() == ""
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr


def _workers(pid: int) -> list[int]:
    """The batch's worker processes: the forkserver's children, or spawn_main children."""
    kids = _children(pid)
    return [g for k in kids for g in _children(k)] + [
        k for k in kids if b"spawn_main" in Path(f"/proc/{k}/cmdline").read_bytes()]


def _loaded(pid: int) -> bool:
    return "onnxruntime" in Path(f"/proc/{pid}/maps").read_text()


def _stopped_while_loading(proc: subprocess.Popen, count: int) -> list[int]:
    """Wait for the batch's first ``count`` workers and stop each with SIGSTOP as it appears,
    before it has loaded onnxruntime; skips where the machine was too slow to catch them."""
    deadline = time.monotonic() + 30
    stopped: list[int] = []
    while len(stopped) < count and time.monotonic() < deadline and proc.poll() is None:
        for pid in _workers(proc.pid):
            # (Both workers can appear between two polls: stop no more than asked for.)
            if pid not in stopped and len(stopped) < count:
                os.kill(pid, signal.SIGSTOP)
                stopped.append(pid)
        time.sleep(0.001)
    assert len(stopped) == count, "the batch's workers did not start"
    if any(_loaded(pid) for pid in stopped):
        pytest.skip("a worker loaded onnxruntime before it could be stopped")
    return stopped


def test_a_worker_that_dies_while_loading_is_replaced_once_another_has_loaded(frames, tiny_model,
                                                                             tmp_path):
    """Found in stop 25: the test above failed about once in 30 runs on a busy machine. One
    worker had done 4 frames while the other was still loading, the test killed the loading
    one, and the batch ended ("while loading the model") although the model loads fine."""
    n = 12
    folder = frames(tmp_path / "in", n)
    out = tmp_path / "out"
    cmd = [*SPDPOSE, "batch", str(folder), "-o", str(out), "-m", str(tiny_model), "-j", "2", "-q"]
    proc = subprocess.Popen(cmd, start_new_session=True, stderr=subprocess.PIPE, text=True)
    try:
        (held,) = _stopped_while_loading(proc, 1)
        while not _workers(proc.pid)[1:]:  # the second worker, left to load
            time.sleep(0.001)
        results = out / "results.jsonl"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and proc.poll() is None:
            if results.is_file() and results.read_bytes().count(b"\n") >= 2:
                break
            time.sleep(0.005)
        assert proc.poll() is None and not _loaded(held)
        os.kill(held, signal.SIGKILL)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, 9)
    assert proc.returncode == 0, stderr
    done = sorted(Path(d["inputs"]["rgb"]).name for d in lines(results))
    assert done == [f"{i:04d}_color.png" for i in range(n)]
    assert (out / "errors.jsonl").read_text() == ""


def test_a_worker_that_dies_while_loading_before_any_has_loaded_ends_the_batch(frames, tiny_model,
                                                                              tmp_path):
    folder = frames(tmp_path / "in", 4)
    out = tmp_path / "out"
    cmd = [*SPDPOSE, "batch", str(folder), "-o", str(out), "-m", str(tiny_model), "-j", "2", "-q"]
    proc = subprocess.Popen(cmd, start_new_session=True, stderr=subprocess.PIPE, text=True)
    try:
        first, second = _stopped_while_loading(proc, 2)
        os.kill(first, signal.SIGKILL)
        # the batch sees the death within milliseconds; the second needs far longer to load
        os.kill(second, signal.SIGCONT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, 9)
    assert proc.returncode == 2
    assert stderr.strip().splitlines()[-1] == (
        "error: a worker process was killed by SIGKILL while loading the model")
    assert (out / "results.jsonl").read_text() == ""


def test_a_list_line_with_a_nul_byte_is_an_input_error_and_the_rest_runs(frames, tiny_model,
                                                                          tmp_path):
    """Found in stop 9: a frame list of random bytes ended the batch in a ValueError traceback
    (open() refuses a path with a NUL byte, which the read-ahead did not expect)."""
    folder = frames(tmp_path / "in", 1)
    listing = tmp_path / "frames.txt"
    listing.write_bytes(b"bad\x00name_color.png\n"
                        + f"{folder}/0000_color.png {folder}/0000_depth.png\n".encode())
    res = run_cli("batch", listing, "-o", tmp_path / "out", "-m", tiny_model, "--no-timings")
    assert res.exit_code == 1, res.stderr
    assert "Traceback" not in res.stderr
    results = lines(tmp_path / "out" / "results.jsonl")
    assert [Path(d["inputs"]["rgb"]).name for d in results] == ["0000_color.png"]
    (error,) = lines(tmp_path / "out" / "errors.jsonl")
    assert error["kind"] == "input" and "a path with a NUL byte" in error["message"]
