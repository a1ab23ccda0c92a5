import numpy as np
import pytest

from spdpose.geometry.camera import Intrinsics
from spdpose.pipeline.preprocess import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    Window,
    colour_crop,
    crop_window,
    first_occurrences,
    mask_bbox,
    prepare_instance,
    remap_choose,
    sample_choose,
    valid_indices,
)


def test_mask_bbox_is_first_and_last_plus_one():
    m = np.zeros((10, 12), bool)
    m[3:6, 4:9] = True
    m[7, 2] = True
    assert mask_bbox(m) == (3, 2, 8, 9)
    assert mask_bbox(np.zeros((4, 4), bool)) is None


@pytest.mark.parametrize(
    "bbox, expected",
    [
        # 80 x 60 box: 80 // 40 + 1 = 3 -> 120, centred on (140, 230)
        ((100, 200, 180, 260), Window(80, 200, 170, 290)),
        # a 40 px box gets an 80 px window
        ((100, 100, 140, 140), Window(80, 160, 80, 160)),
        # top-left corner: shifted down/right by 15 and 25
        ((0, 0, 50, 30), Window(0, 80, 0, 80)),
        # bottom-right corner of 640x480: shifted up by 25 and left by 20
        ((450, 600, 480, 640), Window(400, 480, 560, 640)),
        # the whole image: capped at 440
        ((0, 0, 479, 639), Window(19, 459, 99, 539)),
    ],
)
def test_crop_window_reference_rule(bbox, expected):
    assert crop_window(bbox, 480, 640) == expected


def test_crop_window_any_image_size():
    # 1280x720, 20x80 box: 120 px window, shifted back against the bottom and right borders
    assert crop_window((700, 1200, 720, 1280), 720, 1280) == Window(600, 720, 1160, 1280)
    # an image smaller than the window: capped at the short side, still inside
    w = crop_window((10, 10, 90, 50), 99, 60)
    assert w == Window(20, 80, 0, 60)
    assert w.size == 60 and w.cmax - w.cmin == 60


def test_valid_indices_need_mask_and_depth():
    mask = np.zeros((6, 6), bool)
    mask[1:4, 1:4] = True
    depth = np.ones((6, 6))
    depth[2, 2] = 0.0
    w = Window(1, 5, 1, 5)
    # window rows 1..4, cols 1..4 -> flat index r*4+c of (r, c) in window coordinates
    expected = [0, 1, 2, 4, 6, 8, 9, 10]
    np.testing.assert_array_equal(valid_indices(mask, depth, w), expected)


def test_sample_choose_wraps_when_short():
    c = np.array([1, 2, 3])
    np.testing.assert_array_equal(sample_choose(c, 7, np.random.default_rng(0)),
                                  [1, 2, 3, 1, 2, 3, 1])
    np.testing.assert_array_equal(sample_choose(c, 3, np.random.default_rng(0)), c)


def test_sample_choose_subset_in_raster_order_when_long():
    c = np.arange(100, 3100)
    s = sample_choose(c, 1024, np.random.default_rng(0))
    assert s.shape == (1024,)
    assert len(np.unique(s)) == 1024 and np.all(np.diff(s) > 0)
    assert set(s) <= set(c)
    again = sample_choose(c, 1024, np.random.default_rng(0))
    np.testing.assert_array_equal(s, again)


def test_remap_choose_hand_computed():
    # window 120, crop 192: ratio 1.6; (row 5, col 7) -> (8, 11) -> 8*192 + 11
    assert remap_choose(np.array([5 * 120 + 7]), 120, 192)[0] == 1547
    # window 440: ratio 192/440; (439, 439) -> floor(191.56) = 191 -> last pixel
    assert remap_choose(np.array([440 * 440 - 1]), 440, 192)[0] == 192 * 192 - 1
    assert remap_choose(np.array([0]), 80, 192)[0] == 0


def test_colour_crop_normalisation():
    rgb = np.zeros((100, 100, 3), np.uint8)
    rgb[:, :] = (255, 128, 0)
    out = colour_crop(rgb, Window(10, 90, 10, 90), 192)
    assert out.shape == (3, 192, 192) and out.dtype == np.float32
    expected = (np.array([255, 128, 0]) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
    np.testing.assert_allclose(out[:, 100, 50], expected, rtol=1e-6)
    np.testing.assert_allclose(out.reshape(3, -1).std(axis=1), 0, atol=1e-6)


def test_colour_crop_takes_the_window_in_rgb_order():
    rgb = np.zeros((50, 50, 3), np.uint8)
    rgb[:25, :, 0] = 255  # red top half
    out = colour_crop(rgb, Window(0, 50, 0, 50), 10)
    red = out[0] * IMAGENET_STD[0] + IMAGENET_MEAN[0]
    assert red[0, 5] == pytest.approx(1.0) and red[9, 5] == pytest.approx(0.0, abs=1e-6)


def test_prepare_instance_points_and_too_few_rule():
    intr = Intrinsics(500.0, 500.0, 32.0, 24.0)
    depth = np.full((48, 64), 0.8)
    rgb = np.zeros((48, 64, 3), np.uint8)
    mask = np.zeros((48, 64), bool)
    mask[20:26, 30:35] = True  # 30 pixels: below the 32-point rule
    inst, n = prepare_instance(rgb, depth, mask, mask_bbox(mask), intr, np.random.default_rng(0),
                               n_pts=16, crop_size=8)
    assert inst is None and n == 30
    mask[20:27, 30:35] = True  # 35 pixels
    inst, n = prepare_instance(rgb, depth, mask, mask_bbox(mask), intr, np.random.default_rng(0),
                               n_pts=16, crop_size=8)
    assert n == 35 and inst.points.shape == (16, 3) and inst.choose.shape == (16,)
    # every sampled point back-projects a masked pixel at 0.8 m
    assert np.allclose(inst.points[:, 2], 0.8)
    u = inst.points[:, 0] * 500 / 0.8 + 32
    v = inst.points[:, 1] * 500 / 0.8 + 24
    assert mask[np.round(v).astype(int), np.round(u).astype(int)].all()
    assert inst.choose.max() < 64 and inst.choose.dtype == np.int64


@pytest.mark.parametrize("n, high", [(1, 5), (1024, 9216), (1024, 300), (50, 3)])
def test_first_occurrences_equals_numpy_unique_return_index(n, high):
    values = np.random.default_rng(n + high).integers(0, high, size=n)
    want = np.unique(values, return_index=True)[1]
    got = first_occurrences(values)
    np.testing.assert_array_equal(got, want)
    assert (values[got][1:] > values[got][:-1]).all()
