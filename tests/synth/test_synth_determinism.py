"""Same seed, same bytes, whatever the number of workers or the first frame."""

from __future__ import annotations

import numpy as np

from spdpose.camera import preset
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
