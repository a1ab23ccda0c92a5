"""Frame discovery: folder layouts, --pattern, line lists (no images are read)."""

from pathlib import Path

import pytest

from spdpose.batch.discovery import (
    associate_tum,
    discover_folder,
    discover_pattern,
    parse_line,
    tasks_from_lines,
)
from spdpose.errors import InputError


def touch(*paths: Path) -> None:
    for p in paths:
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"x")


def test_nocs_layout_nested_and_missing_depth(tmp_path):
    top = tmp_path / "data"
    touch(top / "scene_1/0000_color.png", top / "scene_1/0000_depth.png",
          top / "scene_1/0001_color.png",  # its depth is missing
          top / "scene_2/0000_color.png", top / "scene_2/0000_depth.npy",
          top / "scene_2/0000_mask.png", top / ".hidden/0009_color.png")
    report = discover_folder(str(top))
    got = [(t.rgb, t.depth, t.output) for t in report.frames]
    assert got == [
        (f"{top}/scene_1/0000_color.png", f"{top}/scene_1/0000_depth.png", "scene_1/0000.json"),
        (f"{top}/scene_1/0001_color.png", f"{top}/scene_1/0001_depth.png", "scene_1/0001.json"),
        (f"{top}/scene_2/0000_color.png", f"{top}/scene_2/0000_depth.npy", "scene_2/0000.json"),
    ]
    assert [t.index for t in report.frames] == [0, 1, 2]
    assert report.folders == 2 and report.layouts == {"nocs": 3}
    assert "found 3 frame(s) in 2 folder(s)" in report.describe()


def test_paths_keep_the_spelling_of_input(tmp_path, monkeypatch):
    touch(tmp_path / "d/0000_color.png", tmp_path / "d/0000_depth.png")
    monkeypatch.chdir(tmp_path)
    (task,) = discover_folder("d/").frames
    assert (task.rgb, task.depth, task.output) == ("d/0000_color.png", "d/0000_depth.png", "0000.json")


def test_sibling_folders_by_stem(tmp_path):
    top = tmp_path / "redwood"
    touch(top / "color/000000.jpg", top / "depth/000000.png", top / "color/000001.jpg",
          top / "depth/000002.png", top / "camera_intrinsic.json")
    report = discover_folder(top)
    assert [(Path(t.rgb).name, Path(t.depth).name, t.output, t.problem is None)
            for t in report.frames] == [("000000.jpg", "000000.png", "000000.json", True),
                                        ("000001.jpg", "000001.png", "000001.json", False)]
    assert "no depth image with stem '000001'" in report.frames[1].problem
    assert report.unpaired_depth == 1


def test_output_folder_inside_input_is_not_searched(tmp_path):
    touch(tmp_path / "0000_color.png", tmp_path / "0000_depth.png", tmp_path / "out/0001_color.png")
    report = discover_folder(tmp_path, exclude=[tmp_path / "out"])
    assert [t.output for t in report.frames] == ["0000.json"]


def test_tum_association_file_and_timestamps(tmp_path):
    a = tmp_path / "fr1"
    touch(a / "rgb/1.000000.png", a / "depth/1.010000.png", a / "rgb/2.000000.png",
          a / "depth/2.030000.png")
    (a / "associations.txt").write_text("# t rgb t depth\n1.000000 rgb/1.000000.png 1.010000 "
                                        "depth/1.010000.png\n2.0 depth/2.030000.png 2.0 rgb/2.000000.png\n")
    b = tmp_path / "fr2"
    touch(b / "rgb/5.00.png", b / "depth/5.01.png", b / "rgb/6.00.png", b / "depth/6.50.png")
    (b / "rgb.txt").write_text("# colour\n5.00 rgb/5.00.png\n6.00 rgb/6.00.png\n")
    (b / "depth.txt").write_text("5.01 depth/5.01.png\n6.50 depth/6.50.png\n")
    report = discover_folder(tmp_path)
    got = [(t.rgb.removeprefix(str(tmp_path) + "/"), t.depth.removeprefix(str(tmp_path) + "/"),
            t.output) for t in report.frames]
    assert got == [("fr1/rgb/1.000000.png", "fr1/depth/1.010000.png", "fr1/1.000000.json"),
                   ("fr1/rgb/2.000000.png", "fr1/depth/2.030000.png", "fr1/2.000000.json"),
                   ("fr2/rgb/5.00.png", "fr2/depth/5.01.png", "fr2/5.00.json")]
    assert report.layouts == {"tum": 3}


def test_associate_is_greedy_by_time_difference():
    rgb = [(1.0, "a"), (1.015, "b")]
    depth = [(1.012, "x"), (1.05, "y")]
    assert associate_tum(rgb, depth) == [("b", "x")]


def test_pattern_overrides_discovery(tmp_path):
    touch(tmp_path / "s/0000_color.png", tmp_path / "s/0000_depth.png", tmp_path / "s/0001_color.png",
          tmp_path / "seq/rgb/7.png", tmp_path / "seq/depth/7.png", tmp_path / "x/lonely.png")
    report = discover_pattern(tmp_path, "**/*.png")
    by_name = {Path(t.rgb).name: t for t in report.frames}
    assert set(by_name) >= {"0000_color.png", "7.png", "lonely.png"}
    assert by_name["7.png"].depth == str(tmp_path / "seq/depth/7.png")
    assert by_name["7.png"].output == "seq/7.json"
    assert by_name["0001_color.png"].depth.endswith("s/0001_depth.png")
    assert "no depth image found" in by_name["lonely.png"].problem


def test_collisions_are_recorded_not_overwritten(tmp_path):
    touch(tmp_path / "0000_color.png", tmp_path / "0000_rgb.png", tmp_path / "0000_depth.png")
    first, second = discover_folder(tmp_path).frames
    assert first.problem is None and "already used" in second.problem


def test_line_parsing(tmp_path):
    spaced = tmp_path / "a b_color.png"
    touch(spaced)
    assert parse_line("x_color.png\n") == ("x_color.png", None)
    assert parse_line("rgb/1.png  depth/1.png") == ("rgb/1.png", "depth/1.png")
    assert parse_line("rgb 1.png\tdepth 1.png") == ("rgb 1.png", "depth 1.png")
    assert parse_line(f"{spaced}\n") == (str(spaced), None)
    assert parse_line("   ") is None and parse_line("# comment") is None
    with pytest.raises(InputError, match="3 fields"):
        parse_line("a b c")
    with pytest.raises(InputError, match="a path with a NUL byte"):
        parse_line("a\0b_color.png")


def test_tasks_from_lines_stream(tmp_path):
    touch(tmp_path / "0000_color.png", tmp_path / "0000_depth.png")
    lines = iter([f"{tmp_path}/0000_color.png\n", "\n", "a b c\n", "plain.png\n",
                  f"{tmp_path}/0000_color.png {tmp_path}/0000_depth.png\n"])
    tasks = tasks_from_lines(lines)
    first = next(tasks)  # lazily: the first task comes before the list ends
    assert first.depth == f"{tmp_path}/0000_depth.png" and first.problem is None
    rest = list(tasks)
    assert "3 fields" in rest[0].problem
    assert "NOCS-style" in rest[1].problem
    assert "already used" in rest[2].problem
    assert [t.index for t in [first, *rest]] == [0, 1, 2, 3]
