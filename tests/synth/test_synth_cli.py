from __future__ import annotations

import json

import numpy as np

from spdpose.synth.writer import read_ply

from ..cli_runner import run_cli


def test_synth_out_is_synth_scenes(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    r1 = run_cli("synth", a, "--frames", "2", "--seed", "5", "--width", "160", "--height", "120")
    r2 = run_cli("synth", "scenes", b, "--frames", "2", "--seed", "5", "--width", "160",
                 "--height", "120", "--workers", "2")
    assert r1.exit_code == 0, r1.stderr
    assert r2.exit_code == 0, r2.stderr
    assert "frames/s" in r1.stderr and "bottle" in r1.stderr
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(p.name for p in b.iterdir())
    for n in names:
        assert (a / n).read_bytes() == (b / n).read_bytes(), n
    intr = json.loads((a / "intrinsics.json").read_text())
    assert (intr["width"], intr["height"]) == (160, 120)
    assert intr["fx"] == 577.5 / 4


def test_synth_with_intrinsics_file(tmp_path):
    k = tmp_path / "k.json"
    k.write_text(json.dumps({"fx": 300.0, "fy": 300.0, "cx": 100.0, "cy": 80.0}))
    r = run_cli("synth", tmp_path / "o", "-n", "1", "--intrinsics", k, "--width", "200",
                "--height", "160", "--exact", "-q")
    assert r.exit_code == 0, r.stderr
    label = json.loads((tmp_path / "o" / "0000_label.json").read_text())
    assert label["intrinsics"]["fx"] == 300.0 and label["sensor_model"] is False
    assert r.stderr == ""


def test_synth_bad_input(tmp_path):
    r = run_cli("synth", tmp_path / "o", "--camera", "nope")
    assert r.exit_code == 2 and "unknown camera" in r.stderr
    k = tmp_path / "k.json"
    k.write_text("{}")
    r = run_cli("synth", tmp_path / "o", "--camera", "real275", "--intrinsics", k)
    assert r.exit_code == 2 and "not both" in r.stderr
    f = tmp_path / "file"
    f.write_text("x")
    r = run_cli("synth", f, "-n", "1")
    assert r.exit_code == 2 and "not a folder" in r.stderr
    r = run_cli("synth", tmp_path / "o", "--frames", "0")
    assert r.exit_code == 2
    assert "Traceback" not in r.stderr


def test_synth_shapes_and_check(tmp_path):
    out = tmp_path / "shapes"
    r = run_cli("synth", "shapes", out, "--per-category", "3", "--seed", "1", "--points", "128")
    assert r.exit_code == 0, r.stderr
    assert "CD median" in r.stderr and "floor" in r.stderr
    index = json.loads((out / "shapes.json").read_text())
    assert len(index["models"]) == 18 and set(index["variety"]) == {
        "bottle", "bowl", "camera", "can", "laptop", "mug"}
    m = index["models"][0]
    v, f = read_ply(out / m["mesh"])
    np.testing.assert_allclose(np.ptp(v, axis=0), m["nocs_extent"], atol=1e-6)
    assert f.max() < len(v)
    pts = np.load(out / "bottle" / "points.npy")
    assert pts.shape == (3, 128, 3) and pts.dtype == np.float32
    r = run_cli("synth", "shapes", tmp_path / "s2", "-n", "1", "-c", "teapot")
    assert r.exit_code == 2 and "unknown category" in r.stderr

    scenes = tmp_path / "scenes"
    assert run_cli("synth", scenes, "-n", "2", "--exact", "-q").exit_code == 0
    r = run_cli("synth", "check", scenes)
    assert r.exit_code == 0, r.stderr
    assert "rotation (deg)" in r.stderr
    r = run_cli("synth", "check", tmp_path)
    assert r.exit_code == 2 and "NNNN_label.json" in r.stderr
