"""Inputs that must work or warn (odd paths, 16-bit colour, implausible depth scales), output
folders that cannot be written, and batches that keep going past bad frames."""

from __future__ import annotations

import json
import shutil
import subprocess

import cv2
import numpy as np
import pytest

from ..cli_runner import run_cli
from .conftest import FRAME_KEYS, assert_refused, no_partial_files


def _doc(res) -> dict:
    assert res.exit_code == 0, res.stderr
    return json.loads(res.stdout)


def test_paths_with_spaces_and_non_ascii_work_with_a_model(frame, tmp_path, tiny_model):
    odd = tmp_path / "données d'été" / "scène 1 ✓"
    odd.mkdir(parents=True)
    names = {k: odd / f"Bild {k} ü.{frame[k].suffix.lstrip('.')}" for k in FRAME_KEYS}
    for k in FRAME_KEYS:
        shutil.copy(frame[k], names[k])
    depth = cv2.imread(str(frame["depth"]), cv2.IMREAD_UNCHANGED)
    npy = odd / "tiefe 深度.npy"
    np.save(npy, depth.astype(np.float32) / 1000.0)
    model = odd / "modèle ñ.onnx"
    shutil.copy(tiny_model, model)
    out = tmp_path / "sortie à ø"
    res = run_cli("predict", names["rgb"], npy, "--masks", names["mask"], "--meta", names["meta"],
                  "--intrinsics", names["intrinsics"], "--model", model, "-o", out, "--overlay")
    assert res.exit_code == 0, res.stderr
    doc = json.loads((out / "Bild rgb ü.json").read_text(encoding="utf-8"))
    assert doc["inputs"]["depth"] == str(npy) and doc["inputs"]["masks"] == str(names["mask"])
    assert [o["status"] for o in doc["objects"]] == ["ok"] * 4
    assert (out / "Bild rgb ü_overlay.png").is_file()
    assert all((out / o["reconstruction"]).is_file() for o in doc["objects"])
    assert no_partial_files(out) == []


def test_batch_list_with_spaces_and_non_ascii(frame, tmp_path):
    odd = tmp_path / "répertoire 1"
    odd.mkdir()
    for k in FRAME_KEYS:
        shutil.copy(frame[k], odd / frame[k].name.replace("0000", "trame é 7"))
    rgb, depth = odd / "trame é 7_color.png", odd / "trame é 7_depth.png"
    listing = tmp_path / "liste ü.txt"
    listing.write_text(f"{rgb}\t{depth}\n", encoding="utf-8")
    out = tmp_path / "sortie"
    res = run_cli("batch", listing, "-o", out, "--nocs-maps", "-q", "--no-ply")
    assert res.exit_code == 0, res.stderr
    doc = json.loads((out / "trame é 7.json").read_text(encoding="utf-8"))
    assert len(doc["objects"]) == 4


def test_16_bit_colour_is_reduced_with_a_warning(frame):
    bgr = cv2.imread(str(frame["rgb"]))
    cv2.imwrite(str(frame["rgb"]), bgr.astype(np.uint16) * 257)
    res = run_cli("predict", frame["rgb"], frame["depth"], "--nocs-map", frame["coord"], "-o", "-")
    doc = _doc(res)
    warning = f"{frame['rgb']}: 16-bit colour reduced to 8 bits"
    assert warning in doc["warnings"]
    # The console folds a long path at any character, so compare without whitespace.
    assert "".join(f"warning: {warning}".split()) in "".join(res.stderr.split())
    assert [o["status"] for o in doc["objects"]] == ["ok"] * 4


@pytest.mark.parametrize("scale", [1.0, 1e6])
def test_depth_scale_off_by_1000_warns(frame, scale):
    mm = cv2.imread(str(frame["depth"]), cv2.IMREAD_UNCHANGED).astype(np.float64)
    median = float(np.median(mm[mm > 0] / scale))
    res = run_cli("predict", frame["rgb"], frame["depth"], "--nocs-map", frame["coord"], "-o", "-",
                  "--depth-scale", str(scale))
    doc = _doc(res)
    warning = (f"{frame['depth']}: median depth {median:.4g} m is implausible; check "
               f"--depth-scale (now {scale:g} units per metre)")
    assert doc["warnings"][0] == warning
    # every box is then 1000x off too, and each object says so (the implausible-size warning)
    rest = doc["warnings"][1:]
    assert len(rest) == len(doc["objects"]) and all("box diagonal" in w for w in rest)
    assert doc["inputs"]["depth_scale"] == scale


def test_plausible_depth_scale_gives_no_warning(frame):
    doc = _doc(run_cli("predict", frame["rgb"], frame["depth"], "--nocs-map", frame["coord"],
                       "-o", "-"))
    assert doc["warnings"] == []


@pytest.fixture()
def read_only_dir(tmp_path):
    """An empty folder on a read-only bind mount (as root, permission bits do not stop writes)."""
    folder = tmp_path / "ro"
    folder.mkdir()
    res = subprocess.run(["mount", "--bind", "-o", "ro", str(folder), str(folder)],
                         capture_output=True, text=True, check=False)
    if res.returncode != 0:
        pytest.skip(f"cannot make a read-only bind mount here ({res.stderr.strip()})")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], check=True)


def test_output_folder_not_writable(frame, read_only_dir):
    res = run_cli("predict", frame["rgb"], frame["depth"], "--nocs-map", frame["coord"],
                  "-o", read_only_dir)
    assert_refused(res, read_only_dir, "output folder is not writable", read_only_dir)


def test_output_folder_cannot_be_created(frame, read_only_dir):
    out = read_only_dir / "sub"
    res = run_cli("predict", frame["rgb"], frame["depth"], "--nocs-map", frame["coord"], "-o", out)
    assert_refused(res, out, "cannot create the output folder (Read-only file system)")
    assert not out.exists()


def test_batch_output_folder_not_writable(frame, read_only_dir):
    res = run_cli("batch", frame["rgb"].parent, "-o", read_only_dir, "--nocs-maps", "-q")
    assert res.exit_code == 2, res.stderr
    line = [ln for ln in res.stderr.splitlines() if ln.startswith("error:")]
    assert len(line) == 1 and line[0].startswith(f"error: {read_only_dir}"), res.stderr
    assert "Traceback" not in res.stderr
    assert list(read_only_dir.iterdir()) == []


def test_batch_keeps_going_past_bad_frames(frame, tmp_path):
    folder = frame["rgb"].parent
    for n in ("0001", "0002", "0003", "0004"):
        for k in FRAME_KEYS[:5]:
            shutil.copy(frame[k], folder / frame[k].name.replace("0000", n))
    bad = {
        "0001": ("0001_color.png", "not a readable colour image (truncated or corrupt PNG"),
        "0002": ("0002_depth.png", "depth has no valid pixels (all zero or missing)"),
        "0003": ("0003_mask.png", "mask is 100x100 but the frame is 640x480"),
        "0004": ("0004_meta.txt", "line 1: class id 9 is not one of 0..6"),
    }
    (folder / "0001_color.png").write_bytes((folder / "0001_color.png").read_bytes()[:3000])
    cv2.imwrite(str(folder / "0002_depth.png"), np.zeros((480, 640), np.uint16))
    cv2.imwrite(str(folder / "0003_mask.png"), np.full((100, 100, 3), 255, np.uint8))
    (folder / "0004_meta.txt").write_text("1 9 x\n")
    out = tmp_path / "out"
    res = run_cli("batch", folder, "-o", out, "--nocs-maps", "-q")
    assert res.exit_code == 1, res.stderr
    assert "Traceback" not in res.stderr
    errors = [json.loads(line) for line in (out / "errors.jsonl").read_text().splitlines()]
    assert sorted(e["output"] for e in errors) == [f"{n}.json" for n in sorted(bad)]
    for e in errors:
        name, problem = bad[e["output"][:4]]
        assert e["kind"] == "input", e
        assert e["message"].startswith(f"{folder / name}: {problem}"), e
        assert not (out / e["output"]).exists()
    results = (out / "results.jsonl").read_text().splitlines()
    assert [json.loads(r)["frame"] for r in results] == ["0000"]
    assert len(json.loads((out / "0000.json").read_text())["objects"]) == 4
    assert no_partial_files(out) == []
