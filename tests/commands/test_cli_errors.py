"""Bad input: exit code 2, one line naming the file and the problem, nothing written."""

import json
import shutil

import cv2
import numpy as np
import pytest

from ..cli_runner import run_cli
from ..onnx_models import build_tiny_deformnet


@pytest.fixture()
def frame(box_scene, tmp_path):
    """A private copy of the box scene that each case may damage."""
    folder = tmp_path / "in"
    folder.mkdir()
    for key in ("rgb", "depth", "mask", "coord", "meta", "intrinsics"):
        shutil.copy(box_scene[key], folder / box_scene[key].name)
    return {k: folder / box_scene[k].name for k in
            ("rgb", "depth", "mask", "coord", "meta", "intrinsics")}


def _damage(frame, tmp_path, case):
    """Apply one kind of damage; returns (extra args, the file the message must name)."""
    f = frame
    if case == "missing rgb":
        f["rgb"].unlink()
        return [], f["rgb"]
    if case == "size mismatch":
        cv2.imwrite(str(f["depth"]), np.full((240, 320), 800, np.uint16))
        return [], f["depth"]
    if case == "8-bit depth":
        cv2.imwrite(str(f["depth"]), np.full((480, 640), 80, np.uint8))
        return [], f["depth"]
    if case == "all-zero depth":
        cv2.imwrite(str(f["depth"]), np.zeros((480, 640), np.uint16))
        return [], f["depth"]
    if case == "corrupt png":
        f["rgb"].write_bytes(f["rgb"].read_bytes()[:200])
        return [], f["rgb"]
    if case == "mask size":
        cv2.imwrite(str(f["mask"]), np.full((100, 100, 3), 255, np.uint8))
        return [], f["mask"]
    if case == "unknown category":
        labels = tmp_path / "labels.json"
        labels.write_text(json.dumps({"1": "teapot", "2": "mug", "3": "can", "4": "camera"}))
        return ["--labels", labels, "--masks", f["mask"]], labels
    if case == "label missing":
        f["meta"].write_text("1 5 a\n2 6 b\n3 4 c\n")
        return [], f["meta"]
    if case == "malformed intrinsics":
        f["intrinsics"].write_text('{"fx": 0, "fy": 500, "cx": 320, "cy": 240}')
        return [], f["intrinsics"]
    if case == "no intrinsics":
        f["intrinsics"].unlink()
        return [], f["rgb"]
    if case == "not onnx":
        bad = tmp_path / "model.onnx"
        bad.write_bytes(b"this is not a model")
        return ["--model", bad], bad
    if case == "wrong kind":
        bad = build_tiny_deformnet(tmp_path / "seg.onnx", kind="segmenter")
        return ["--model", bad], bad
    if case == "output is a file":
        out = tmp_path / "out"
        out.write_text("x")
        return ["--output-override", out], out
    raise AssertionError(case)


CASES = ["missing rgb", "size mismatch", "8-bit depth", "all-zero depth", "corrupt png",
         "mask size", "unknown category", "label missing", "malformed intrinsics",
         "no intrinsics", "not onnx", "wrong kind", "output is a file"]


@pytest.mark.parametrize("case", CASES)
def test_bad_input_exit_2_one_line_nothing_written(frame, tmp_path, case):
    extra, culprit = _damage(frame, tmp_path, case)
    out = tmp_path / "out"
    if "--output-override" in extra:
        extra = []
    if not any(a == "--model" for a in extra):
        extra += ["--nocs-map", frame["coord"]]
    res = run_cli("predict", frame["rgb"], frame["depth"], "-o", out, *extra)
    assert res.exit_code == 2, (case, res.stdout, res.stderr)
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, res.stderr
    assert str(culprit) in lines[0], (case, lines[0])
    assert "Traceback" not in res.stderr
    assert res.stdout == ""
    if case != "output is a file":
        assert not out.exists()


def test_no_intrinsics_message_lists_the_ways(frame):
    frame["intrinsics"].unlink()
    res = run_cli("predict", frame["rgb"], frame["depth"], "--nocs-map", frame["coord"])
    assert res.exit_code == 2
    for way in ("--intrinsics", "--camera", "--fx", "intrinsics.json"):
        assert way in res.stderr


def test_no_model_and_no_nocs_map(frame, monkeypatch):
    # an installation without the bundled model files (e.g. a source tree without them)
    monkeypatch.setattr("spdpose.commands.common.default_deformnet", lambda: None)
    res = run_cli("predict", frame["rgb"], frame["depth"])
    assert res.exit_code == 2 and "--model" in res.stderr and "--nocs-map" in res.stderr


def test_paths_with_spaces_and_non_ascii(frame, tmp_path):
    odd = tmp_path / "dossier été" / "scène 1"
    odd.mkdir(parents=True)
    for p in frame.values():
        shutil.copy(p, odd / p.name)
    out = tmp_path / "sortie à"
    res = run_cli("predict", odd / frame["rgb"].name, odd / frame["depth"].name,
                  "--nocs-map", odd / frame["coord"].name, "-o", out)
    assert res.exit_code == 0, res.stderr
    assert (out / "0000.json").is_file()


def test_camera_preset_and_explicit_numbers_agree(frame):
    a = run_cli("predict", frame["rgb"], frame["depth"], "--nocs-map", frame["coord"],
                "--camera", "real275", "-o", "-", "--no-timings")
    b = run_cli("predict", frame["rgb"], frame["depth"], "--nocs-map", frame["coord"],
                "--fx", "591.0125", "--fy", "590.16775", "--cx", "322.525", "--cy", "244.11084",
                "-o", "-", "--no-timings")
    da, db = json.loads(a.stdout), json.loads(b.stdout)
    assert da["intrinsics"]["source"] == "preset:real275" and db["intrinsics"]["source"] == "options"
    assert [o["sRT"] for o in da["objects"]] == [o["sRT"] for o in db["objects"]]
    twice = run_cli("predict", frame["rgb"], frame["depth"], "--nocs-map", frame["coord"],
                    "--camera", "real275", "--fx", "1")
    assert twice.exit_code == 2 and "once" in twice.stderr


def test_quiet_keeps_the_error_line(frame):
    frame["depth"].unlink()
    res = run_cli("predict", frame["rgb"], frame["depth"], "--nocs-map", frame["coord"], "-q")
    assert res.exit_code == 2
    assert res.stderr.startswith("error: ") and str(frame["depth"]) in res.stderr


def test_input_errors_survive_pickling_with_their_fields():
    # Worker processes send errors back pickled; a broken reduction turned one bad frame into
    # an unrelated BrokenProcessPool.
    import pickle

    from spdpose.errors import InputError

    err = pickle.loads(pickle.dumps(InputError("scenes/0001_depth.png", "no valid pixels")))
    assert isinstance(err, InputError)
    assert (err.source, err.problem) == ("scenes/0001_depth.png", "no valid pixels")
    assert str(err) == "scenes/0001_depth.png: no valid pixels"
    bare = pickle.loads(pickle.dumps(InputError(None, "--steps must be positive")))
    assert bare.source is None and str(bare) == "--steps must be positive"


def test_log_lines_stay_whole_off_a_terminal(box_scene, tmp_path):
    """stderr captured (a file or pipe, as in a redirected log): a message with a path of 200
    characters is still one line, not cut at 80 columns.
    """
    out = tmp_path / ("d" * 200) / "out"
    res = run_cli("predict", box_scene["rgb"], box_scene["depth"], "--nocs-map",
                  box_scene["coord"], "-o", out, "--no-ply")
    assert res.exit_code == 0, res.stderr
    assert f"wrote 1 file(s) to {out}" in res.stderr.splitlines()


def test_tables_keep_their_layout_off_a_terminal(capsys):
    from rich.table import Table

    from spdpose.commands.common import stderr_console

    console = stderr_console()
    assert not console.is_terminal
    width = console.width  # 80 off a terminal, unless COLUMNS says otherwise
    table = Table("word")
    table.add_row(" ".join(["word"] * width))  # 5 x width characters: wrapped inside its cell
    console.print(table)
    console.print("x" * (width + 70))
    lines = capsys.readouterr().err.splitlines()
    assert lines[-1] == "x" * (width + 70)
    assert len(lines) > 8 and max(len(line) for line in lines[:-1]) == width
