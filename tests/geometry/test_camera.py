import json

import numpy as np
import pytest

from spdpose.errors import InputError
from spdpose.geometry.camera import PRESETS, Intrinsics, backproject, preset, project
from spdpose.io.intrinsics import find_intrinsics_beside, load_intrinsics

from ..cli_runner import run_cli
from ..conftest import shared_data


def test_presets_match_the_datasets():
    r = preset("REAL275")
    assert (r.fx, r.fy, r.cx, r.cy) == (591.0125, 590.16775, 322.525, 244.11084)
    c = PRESETS["camera25"]
    assert (c.fx, c.fy, c.cx, c.cy) == (577.5, 577.5, 319.5, 239.5)
    with pytest.raises(InputError, match="unknown camera 'kinect'"):
        preset("kinect")


def test_json_object(tmp_path):
    p = tmp_path / "k.json"
    p.write_text(json.dumps({"fx": 600, "fy": 601.5, "cx": 320, "cy": 240, "width": 640,
                             "height": 480}))
    assert load_intrinsics(p) == Intrinsics(600, 601.5, 320, 240, 640, 480)


def test_open3d_json_is_column_major(tmp_path):
    p = tmp_path / "camera_x.json"
    p.write_text(json.dumps({"width": 640, "height": 480,
                             "intrinsic_matrix": [525.0, 0, 0, 0, 526.0, 0, 319.5, 239.5, 1]}))
    k = load_intrinsics(p)
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (525, 526, 319.5, 239.5, 640, 480)


def test_real_open3d_primesense_file():
    k = load_intrinsics(shared_data("real", "primesense-open3d", "camera_primesense.json"))
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (525, 525, 319.5, 239.5, 640, 480)


def test_matrix_formats(tmp_path):
    m = [[610.0, 0, 330.0], [0, 612.0, 250.0], [0, 0, 1]]
    (tmp_path / "a.json").write_text(json.dumps(m))
    (tmp_path / "b.txt").write_text("610 0 330\n0 612 250\n0 0 1\n")
    np.save(tmp_path / "c.npy", np.array(m))
    (tmp_path / "d.json").write_text(json.dumps({"K": m}))
    for name in ("a.json", "b.txt", "c.npy", "d.json"):
        k = load_intrinsics(tmp_path / name)
        assert (k.fx, k.fy, k.cx, k.cy) == (610, 612, 330, 250), name


@pytest.mark.parametrize(
    "content, message",
    [
        ({"fx": 0, "fy": 500, "cx": 1, "cy": 1}, "focal length must be positive"),
        ({"fx": -5, "fy": 500, "cx": 1, "cy": 1}, "focal length must be positive"),
        ({"fx": "a", "fy": 500, "cx": 1, "cy": 1}, "fx must be a number"),
        ({"fx": 500, "fy": 500, "cx": 1}, "missing cy"),
        ([[1, 2], [3, 4]], "must be 3x3"),
        ([[500, 0, 1], [0, 500, 1], [0, 1, 1]], "not a pinhole camera matrix"),
        ({"fx": 500, "fy": 500, "cx": 1, "cy": 1, "width": -3}, "width must be a positive"),
        ("hello", "must be an object or a 3x3 list"),
    ],
)
def test_malformed_intrinsics_name_file_and_problem(tmp_path, content, message):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(content))
    with pytest.raises(InputError, match=message) as err:
        load_intrinsics(p)
    assert str(p) in str(err.value)


def test_unparseable_and_missing_files(tmp_path):
    p = tmp_path / "k.txt"
    p.write_text("fx=1 fy=2")
    with pytest.raises(InputError, match="neither JSON nor"):
        load_intrinsics(p)
    with pytest.raises(InputError, match="not found"):
        load_intrinsics(tmp_path / "nope.json")


def test_principal_point_outside_image():
    k = Intrinsics(500, 500, 700, 240)
    with pytest.raises(InputError, match="outside the 640x480 image"):
        k.check_image(640, 480)
    with pytest.raises(InputError, match="for 1280x720 images"):
        Intrinsics(500, 500, 320, 240, 1280, 720).check_image(640, 480)


def test_find_intrinsics_beside(tmp_path):
    (tmp_path / "color").mkdir()
    img = tmp_path / "color" / "0001.png"
    assert find_intrinsics_beside(img) is None
    (tmp_path / "camera_primesense.json").write_text("{}")
    assert find_intrinsics_beside(img) == (tmp_path / "camera_primesense.json").resolve()
    (tmp_path / "color" / "intrinsics.json").write_text("{}")
    assert find_intrinsics_beside(img).name == "intrinsics.json"


def test_backproject_then_project_round_trip():
    k = PRESETS["real275"]
    depth = np.full((480, 640), 0.75)
    rows, cols = np.array([0, 100, 479]), np.array([0, 322, 639])
    pts = backproject(depth, k, rows, cols)
    # hand-computed: x = (u - cx) z / fx
    assert pts[1, 0] == pytest.approx((322 - 322.525) * 0.75 / 591.0125, rel=1e-6)
    assert pts[2, 1] == pytest.approx((479 - 244.11084) * 0.75 / 590.16775, rel=1e-6)
    np.testing.assert_allclose(project(pts, k), np.stack([cols, rows], 1), atol=1e-3)


@pytest.mark.parametrize("fx, fy, ok", [
    (64.0, 64.0, True),  # 0.1 x 640: the widest accepted
    (12800.0, 12800.0, True),  # 20 x 640
    (591.0125, 590.16775, True),  # REAL275
    (63.9, 500.0, False),
    (500.0, 12801.0, False),
    (1e308, 1e308, False),
    (1e-3, 1e-3, False),
])
def test_focal_lengths_outside_any_real_camera_are_refused(fx, fy, ok):
    k = Intrinsics(fx, fy, 320, 240)
    if ok:
        k.check_image(640, 480)
    else:
        name = "fx" if not 64 <= fx <= 12800 else "fy"
        with pytest.raises(InputError, match=f"focal length {name}=.* outside 0.1x..20x the "
                           r"image width \(64..12800 px for 640x480\)"):
            k.check_image(640, 480)


def test_absurd_focal_lengths_on_the_command_line(box_scene, tmp_path):
    out = tmp_path / "out"
    res = run_cli("predict", box_scene["rgb"], box_scene["depth"], "--nocs-map",
                  box_scene["coord"], "--fx", "1e308", "--fy", "1e308", "--cx", "320", "--cy",
                  "240", "-o", out)
    assert res.exit_code == 2
    assert [line for line in res.stderr.splitlines() if line.startswith("error")] == [
        "error: --fx/--fy/--cx/--cy: focal length fx=1e+308 px is outside 0.1x..20x the image "
        "width (64..12800 px for 640x480): no real camera has it"]
    assert not out.exists()
