"""Same seed, same bytes, whatever the number of workers or the first frame."""

from __future__ import annotations

import numpy as np

from spdpose.geometry.camera import preset
from spdpose.synth import GeneratorConfig, generate_scenes


def _files(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def test_workers_and_start_do_not_change_bytes(tmp_path):
    config = GeneratorConfig(preset("camera25"), 320, 240, seed=12, model_points=64)
    one, two, tail = tmp_path / "one", tmp_path / "two", tmp_path / "tail"
    s1 = generate_scenes(one, config, 4, workers=1)
    s2 = generate_scenes(two, config, 4, workers=2)
    generate_scenes(tail, config, 2, start=2, workers=1)
    a, b, c = _files(one), _files(two), _files(tail)
    assert len(a) == 4 * 7 + 1
    assert a == b
    for name, data in c.items():
        assert a[name] == data, name
    assert s1.instances == s2.instances and s1.frames == s2.frames == 4
    pts = np.load(one / "0000_points.npy")
    assert pts.shape[1:] == (64, 3) and np.abs(pts).max() <= 0.5


def test_seed_changes_the_scene(tmp_path):
    base = GeneratorConfig(preset("camera25"), 160, 120, seed=1)
    generate_scenes(tmp_path / "a", base, 1)
    other = GeneratorConfig(preset("camera25"), 160, 120, seed=2)
    generate_scenes(tmp_path / "b", other, 1)
    assert (tmp_path / "a/0000_color.png").read_bytes() != (tmp_path / "b/0000_color.png"
                                                            ).read_bytes()


def test_a_view_without_valid_depth_is_drawn_again():
    # With a sensor that sees nothing beyond 0.8 m, most first draws of the viewpoint (0.4 to
    # 1.5 m away) would give a depth image with no valid pixel, which no reader accepts.
    from spdpose.synth.generate import frame_rng, render_frame
    from spdpose.synth.render import Renderer
    from spdpose.synth.scene import sample_scene
    from spdpose.synth.sensor import SensorModel

    redrawn = {}
    for far in (0.8, 5.0):  # 5 m: the default sensor
        config = GeneratorConfig(preset("camera25"), 160, 120, seed=5,
                                 sensor=SensorModel(range_m=(0.2, far)))
        renderer = Renderer(config.intrinsics, 160, 120)
        redrawn[far] = 0
        for i in range(4):
            frame = render_frame(i, config, renderer)
            assert (frame.depth_mm > 0).any() and frame.label["instances"]
            # A redraw (for no labelled object, or now for no valid depth) moves the camera.
            first = sample_scene(frame_rng(5, i), config.intrinsics, 160, 120, config.scene,
                                 f"s5f{i:04d}")
            redrawn[far] += frame.label["camera"]["distance_m"] != first.distance_m
    assert redrawn[0.8] >= redrawn[5.0] + 2
