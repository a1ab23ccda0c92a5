"""The light RGB-D segmenter: input encoding, depth edges and instance extraction against
hand-made answers, the contract checks, and (with torch) one training step + export.
"""

import json

import numpy as np
import pytest

from spdpose.detect.onnx_segmenter import OnnxSegmenter
from spdpose.detect.registry import open_segmenter
from spdpose.detect.rgbd import RgbdInputSpec, depth_edges, encode_input, instances_from_logits, resize_frame
from spdpose.errors import InputError

from ..cli_runner import run_cli
from ..precision_check import assert_bf16_follows_fp32
from ..scenes import copy_with_blank_depth


@pytest.fixture(scope="module")
def two_scenes(tmp_path_factory):
    """Two synthetic 320x240 frames (read only: copy before changing them)."""
    pytest.importorskip("torch")  # only the training tests use them
    out = tmp_path_factory.mktemp("scenes")
    res = run_cli("synth", out, "--frames", "2", "--seed", "4", "--width", "320",
                  "--height", "240", "-q")
    assert res.exit_code == 0, res.stderr
    return out


def test_encode_input_pads_normalises_and_centres_depth():
    spec = RgbdInputSpec(input_scale=0.5, stride=16, depth_unit_m=0.25)
    rgb = np.full((20, 30, 3), 255, np.uint8)
    depth = np.full((20, 30), 1.0, np.float32)
    depth[0, 0] = 0.0
    depth[5, 5] = 1.5
    x = encode_input(rgb, depth, spec)
    assert x.shape == (5, 32, 32)
    assert np.allclose(x[0, :20, :30], (1.0 - 0.485) / 0.229)
    assert np.all(x[:, 20:, :] == 0) and np.all(x[:, :, 30:] == 0)
    assert x[3, 5, 5] == pytest.approx(0.5 / 0.25)  # 0.5 m above the median, in 0.25 m units
    assert x[3, 0, 0] == 0 and x[4, 0, 0] == 0 and x[4, 1, 1] == 1
    assert np.count_nonzero(x[3]) == 1


def test_resize_frame_halves_and_keeps_depth_values():
    rgb = np.zeros((480, 640, 3), np.uint8)
    depth = np.zeros((480, 640))
    depth[100:200, 100:300] = 0.8
    small_rgb, small_d = resize_frame(rgb, depth, RgbdInputSpec())
    assert small_rgb.shape == (240, 320, 3) and small_d.shape == (240, 320)
    assert set(np.unique(small_d)) == {0.0, np.float32(0.8)}  # nearest: no mixed depths


def test_depth_edges_mark_both_sides_of_a_step_only():
    d = np.full((6, 8), 1.0)
    d[:, 4:] = 1.2  # 20 cm step between columns 3 and 4
    d[0, 0] = 0.0  # a hole is no edge
    d[5, 1] = 1.01  # 1 cm: below max(1.5 cm, 3 %)
    e = depth_edges(d)
    assert np.array_equal(np.flatnonzero(e.any(axis=0)), [3, 4])
    assert e[:, 3].all() and e[:, 4].all()


def _logits(cls_map: np.ndarray, boundary: np.ndarray, n_cat: int = 6):
    logits = np.full((n_cat + 1, *cls_map.shape), -5.0, np.float32)
    for c in range(n_cat + 1):
        logits[c][cls_map == c] = 5.0
    return logits, np.where(boundary, 5.0, -5.0).astype(np.float32)


def test_touching_instances_split_at_the_predicted_boundary():
    cls = np.zeros((40, 60), int)
    cls[10:30, 5:45] = 6  # two mugs side by side, one category region
    cls[2:6, 50:54] = 2  # a 16 px bowl blob: below min_area 20, dropped
    boundary = np.zeros_like(cls, bool)
    boundary[10:30, 24:26] = True
    logits, blogits = _logits(cls, boundary)
    found = instances_from_logits(logits, blogits, np.ones((40, 60)), min_area=20)
    assert [f[0] for f in found] == [5, 5]
    masks = [f[2] for f in found]
    # the boundary pixels are given back to the neighbouring cores: nothing of the region lost
    assert (masks[0] | masks[1]).sum() == 20 * 40 and not (masks[0] & masks[1]).any()
    left = [m for m in masks if m[:, 5].any()][0]
    assert left[10:30, 5:25].all() and not left[:, 25:].any()
    assert all(f[1] == pytest.approx(1.0, abs=1e-3) for f in found)


def test_depth_discontinuity_splits_same_category_objects():
    cls = np.zeros((30, 30), int)
    cls[5:25, 5:25] = 4  # two cans one behind the other, no predicted boundary
    depth = np.full((30, 30), 1.0)
    depth[5:25, 15:25] = 1.3
    logits, blogits = _logits(cls, np.zeros_like(cls, bool))
    assert len(instances_from_logits(logits, blogits, depth)) == 2
    assert len(instances_from_logits(logits, blogits, np.ones((30, 30)))) == 1


def test_open_segmenter_dispatches_and_refuses_other_kinds(scene_segmenter, tiny_model):
    assert isinstance(open_segmenter(scene_segmenter), OnnxSegmenter)
    with pytest.raises(InputError, match="not a segmenter"):
        open_segmenter(tiny_model)


def test_train_segmenter_command_and_detection(two_scenes, tmp_path):
    pytest.importorskip("torch")
    scenes = two_scenes
    out = tmp_path / "seg.onnx"
    res = run_cli("train", "segmenter", scenes, "-o", out, "--steps", "2", "--batch", "2",
                  "--cache", tmp_path / "c", "--class-balance", "0.25", "--log", tmp_path / "log")
    assert res.exit_code == 0, res.stderr
    # The weights logged are the ones of the scenes' own pixel frequencies.
    from spdpose.train.segmenter import class_weights

    frames = np.load(tmp_path / "c" / "classes.npy")
    expected = class_weights(frames, 7, 0.25)
    logged = [line for line in (tmp_path / "log").read_text().splitlines() if "class weights" in line]
    assert len(logged) == 1
    np.testing.assert_allclose([float(v) for v in logged[0].split()[-7:]], expected, atol=1e-3)
    seg = open_segmenter(out)
    assert seg.needs_depth and seg.categories[0] == "bottle" and seg.spec.input_scale == 0.5
    from spdpose.io.images import read_depth, read_rgb

    rgb = read_rgb(scenes / "0000_color.png")
    depth = read_depth(scenes / "0000_depth.png").metres
    dets = seg.detect(rgb, depth, score_threshold=0.0)
    for d in dets:  # an untrained net may find anything, but always well-formed detections
        assert d.mask.shape == (240, 320) and d.mask.any() and 0.0 <= d.score <= 1.0
        y1, x1, y2, x2 = d.bbox
        assert d.mask[y1:y2, x1:x2].sum() == d.mask.sum()
    with pytest.raises(InputError, match="needs the depth"):
        seg.detect(rgb)
    meta = json.loads(json.dumps(seg.info()))
    assert meta["kind"] == "segmenter-rgbd"
    res = run_cli("train", "segmenter", scenes, "-o", tmp_path / "bad.onnx", "--steps", "2",
                  "--cache", tmp_path / "c", "--class-balance", "-1")
    assert res.exit_code == 2 and "--class-balance" in res.stderr
    assert not (tmp_path / "bad.onnx").exists()


def test_bf16_segmenter_losses_follow_float32_and_a_bf16_run_exports(two_scenes, tmp_path):
    torch = pytest.importorskip("torch")
    from spdpose.train.segmenter import (
        RgbdSegNet,
        SegSettings,
        build_frames,
        make_seg_batch,
        segmenter_losses,
    )

    spec = RgbdInputSpec()
    frames = build_frames([two_scenes], tmp_path / "c", spec)
    settings = SegSettings(batch=2)
    batch = make_seg_batch(frames, np.arange(2), spec, settings, np.random.default_rng(0))
    torch.manual_seed(0)
    net = RgbdSegNet(6).eval().to(memory_format=torch.channels_last)  # eval: fixed BN stats
    assert_bf16_follows_fp32(net, lambda p: segmenter_losses(net, batch, settings, None, p))
    # The command trains in bf16 and exports a file that matches its float32 weights.
    out = tmp_path / "seg16.onnx"
    res = run_cli("train", "segmenter", two_scenes, "-o", out, "--steps", "2", "--batch", "2",
                  "--cache", tmp_path / "c", "--precision", "bf16")
    assert res.exit_code == 0, res.stderr
    assert open_segmenter(out).needs_depth
    res = run_cli("train", "segmenter", two_scenes, "-o", tmp_path / "bad.onnx",
                  "--cache", tmp_path / "c", "--precision", "half")
    assert res.exit_code == 2
    assert res.stderr.strip() == "error: --precision: must be one of fp32, bf16, got 'half'"
    res = run_cli("train", "segmenter", two_scenes, "-o", tmp_path / "bad.onnx",
                  "--cache", tmp_path / "c", "--threads", "-3")
    assert res.exit_code == 2
    assert res.stderr.strip() == "error: --threads: must be 0 (PyTorch's default) or more, got -3"
    assert not (tmp_path / "bad.onnx").exists() and not (tmp_path / "bad.pt").exists()


def test_a_resumed_segmenter_run_trains_with_this_commands_settings_and_says_so(two_scenes,
                                                                                tmp_path):
    torch = pytest.importorskip("torch")
    args = ("train", "segmenter", two_scenes, "-o", tmp_path / "seg.onnx", "--batch", "2",
            "--cache", tmp_path / "c")
    res = run_cli(*args, "--steps", "1", "--class-balance", "0.25")
    assert res.exit_code == 0, res.stderr
    assert "resuming" not in res.stderr
    res = run_cli(*args, "--steps", "2", "--class-balance", "0.5", "--lr", "0.001",
                  "--log", tmp_path / "log")
    assert res.exit_code == 0, res.stderr
    assert ("resuming with this command's settings, not the checkpoint's "
            "(lr 0.002 -> 0.001, class_balance 0.25 -> 0.5)") in (tmp_path / "log").read_text()
    saved = torch.load(tmp_path / "seg.pt", weights_only=True)
    assert saved["state"]["step"] == 2
    assert saved["settings"]["class_balance"] == 0.5 and saved["settings"]["lr"] == 0.001


def test_class_weights_against_hand_computed_frequencies():
    pytest.importorskip("torch")
    from spdpose.train.segmenter import class_weights

    # 6 background pixels, 2 of class 1, none of class 2, one ignored (255).
    classes = np.array([[[0, 0, 0, 255], [0, 0, 0, 1], [1, 255, 255, 255]]], np.uint8)
    w = class_weights(classes, 3, 0.5)
    f0, f1 = 0.75, 0.25
    raw = np.array([f0 ** -0.5, f1 ** -0.5])
    raw /= f0 * raw[0] + f1 * raw[1]
    np.testing.assert_allclose(w, [raw[0], raw[1], raw[1]], rtol=1e-6)
    assert abs(f0 * w[0] + f1 * w[1] - 1.0) < 1e-6  # the pixel-weighted mean weight is 1
    np.testing.assert_array_equal(class_weights(classes, 3, 0.0), np.ones(3, np.float32))
    with pytest.raises(ValueError, match="no labelled pixels"):
        class_weights(np.full((1, 2, 2), 255, np.uint8), 3, 0.5)


def test_segmenter_frames_skip_a_frame_without_valid_depth(two_scenes, tmp_path):
    pytest.importorskip("torch")
    from spdpose.train.segmenter import build_frames

    spec = RgbdInputSpec()
    full = build_frames([two_scenes], tmp_path / "full", spec)
    scenes = copy_with_blank_depth(two_scenes, tmp_path / "scenes", "0000")
    lines = []
    frames = build_frames([scenes], tmp_path / "cache", spec, workers=2, log=lines.append)
    assert frames.rgb.shape[0] == 1  # frame 0001 alone
    np.testing.assert_array_equal(frames.classes[0], full.classes[1])
    assert any("0000_depth.png" in line and "no valid pixels" in line for line in lines)
    assert json.loads((tmp_path / "cache" / "cache.json").read_text())["skipped_frames"] == 1
