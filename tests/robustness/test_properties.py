"""Property tests (hypothesis): random shapes, dtypes and values never make the readers or the
pre-processing raise anything but the documented InputError, and RANSAC-Umeyama on random
correspondences never returns a non-rotation or a NaN."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import cv2
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from spdpose.errors import InputError
from spdpose.geometry.align import ransac_umeyama, umeyama
from spdpose.geometry.camera import Intrinsics
from spdpose.io.images import read_depth, read_rgb
from spdpose.io.intrinsics import load_intrinsics
from spdpose.io.nocs_files import read_instance_mask, read_meta, read_nocs_map
from spdpose.pipeline.preprocess import (
    MIN_POINTS,
    crop_window,
    mask_bbox,
    prepare_instance,
    remap_choose,
    sample_choose,
)

FAST = settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck),
                database=None)
SCRATCH = Path(tempfile.mkdtemp(prefix="spdpose-props-"))

# ---- readers ------------------------------------------------------------------------------------

PNG_DTYPES = st.sampled_from([np.uint8, np.uint16])
shapes = st.tuples(st.integers(1, 24), st.integers(1, 24), st.sampled_from([0, 1, 2, 3, 4]))


@st.composite
def png_arrays(draw) -> np.ndarray:
    h, w, c = draw(shapes)
    shape = (h, w) if c == 0 else (h, w, c)
    if c == 2:  # OpenCV writes no 2-channel PNG
        shape = (h, w)
    return draw(hnp.arrays(draw(PNG_DTYPES), shape))


def _png(arr: np.ndarray, name: str) -> Path:
    path = SCRATCH / name
    assert cv2.imwrite(str(path), arr)
    return path


@FAST
@given(png_arrays(), st.sampled_from([1.0, 1000.0, 5000.0, 1e9]))
def test_png_readers_give_arrays_or_input_errors(arr, scale):
    path = _png(arr, "img.png")
    for read in (read_rgb, lambda p: read_depth(p, scale), read_instance_mask, read_nocs_map):
        try:
            out = read(path)
        except InputError as err:
            assert err.source == str(path)
            continue
        if read is read_rgb:
            assert out.dtype == np.uint8 and out.shape == (*arr.shape[:2], 3)
        elif read is read_instance_mask:
            assert out.shape == arr.shape[:2] and out.dtype == np.int32
        elif read is read_nocs_map:
            assert out.shape == (*arr.shape[:2], 3) and np.abs(out).max() <= 0.5
        else:
            m = out.metres
            assert m.shape == arr.shape[:2] and np.isfinite(m).all() and (m >= 0).all()
            assert (m > 0).any()


NPY_DTYPES = st.sampled_from([np.float16, np.float32, np.float64, np.uint16, np.int32, np.uint8,
                              np.bool_, np.complex64, np.int64])


@FAST
@given(hnp.arrays(NPY_DTYPES, hnp.array_shapes(min_dims=0, max_dims=4, max_side=12)))
def test_npy_depth_gives_metres_or_input_errors(arr):
    path = SCRATCH / "depth.npy"
    np.save(path, arr)
    try:
        depth = read_depth(path)
    except InputError as err:
        assert err.source == str(path)
        return
    assert depth.metres.ndim == 2 and np.isfinite(depth.metres).all()
    assert (depth.metres >= 0).all() and (depth.metres > 0).any()


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=5),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=3),
                                                                      children, max_size=4),
    max_leaves=12)
intrinsics_docs = st.one_of(
    json_values,
    st.fixed_dictionaries({k: json_values | st.floats() for k in ("fx", "fy", "cx", "cy")},
                          optional={"width": json_values, "height": json_values}),
    st.fixed_dictionaries({"K": st.lists(st.lists(st.floats() | st.integers(), max_size=4),
                                         max_size=4)}),
    st.fixed_dictionaries({"intrinsic_matrix": st.lists(st.floats() | st.integers(), max_size=10),
                           "width": json_values}))


@FAST
@given(intrinsics_docs)
def test_intrinsics_json_gives_a_camera_or_input_errors(doc):
    path = SCRATCH / "K.json"
    path.write_text(json.dumps(doc))
    try:
        intr = load_intrinsics(path)
    except InputError as err:
        assert err.source == str(path)
        return
    assert isinstance(intr, Intrinsics) and intr.fx > 0 and intr.fy > 0
    assert np.isfinite(intr.matrix).all()


@FAST
@given(st.lists(st.lists(st.text(alphabet="0123456789 -x.\t", max_size=6), max_size=5),
                max_size=6))
def test_meta_gives_entries_or_input_errors(lines):
    path = SCRATCH / "m_meta.txt"
    path.write_text("\n".join(" ".join(fields) for fields in lines))
    try:
        entries = read_meta(path)
    except InputError as err:
        assert err.source == str(path)
        return
    assert entries and len({e.instance_id for e in entries}) == len(entries)
    assert all(0 <= e.class_id <= 6 for e in entries)


# ---- pre-processing ---------------------------------------------------------------------------


@st.composite
def boxes_in_images(draw):
    h, w = draw(st.integers(2, 900)), draw(st.integers(2, 900))
    y1, x1 = draw(st.integers(0, h - 1)), draw(st.integers(0, w - 1))
    y2, x2 = draw(st.integers(y1 + 1, h)), draw(st.integers(x1 + 1, w))
    return (y1, x1, y2, x2), h, w, draw(st.sampled_from([40, 100, 440, 2000]))


@settings(FAST, max_examples=200)
@given(boxes_in_images())
def test_crop_window_is_a_square_inside_the_image(case):
    bbox, h, w, cap = case
    win = crop_window(bbox, h, w, max_size=cap)
    assert 0 <= win.rmin < win.rmax <= h and 0 <= win.cmin < win.cmax <= w
    assert win.rmax - win.rmin == win.cmax - win.cmin == win.size
    assert win.size <= min(cap, h, w) and win.size % 2 == 0


@settings(FAST, max_examples=100)
@given(st.integers(1, 300), st.integers(1, 600), st.integers(0, 2**32 - 1))
def test_sample_choose_keeps_valid_indices(k, n_pts, seed):
    valid = np.sort(np.random.default_rng(seed).choice(10_000, size=k, replace=False))
    out = sample_choose(valid, n_pts, np.random.default_rng(seed))
    assert out.shape == (n_pts,) and np.isin(out, valid).all()
    if k > n_pts:
        assert len(np.unique(out)) == n_pts and (np.diff(out) > 0).all()


@settings(FAST, max_examples=100)
@given(st.integers(2, 440), st.integers(8, 256), st.integers(0, 2**32 - 1))
def test_remap_choose_lands_inside_the_crop(window, crop, seed):
    choose = np.random.default_rng(seed).integers(0, window * window, size=50)
    out = remap_choose(choose, window, crop)
    assert ((out >= 0) & (out < crop * crop)).all()


@st.composite
def instances(draw):
    h, w = draw(st.integers(1, 40)), draw(st.integers(1, 40))
    mask = draw(hnp.arrays(np.bool_, (h, w)))
    depth = draw(hnp.arrays(np.float64, (h, w), elements=st.sampled_from([0.0, 0.3, 1.0, 7.5])))
    return mask, depth


@FAST
@given(instances(), st.integers(0, 2**32 - 1))
def test_prepare_instance_on_random_masks_and_depth(inst, seed):
    mask, depth = inst
    h, w = mask.shape
    bbox = mask_bbox(mask)
    if bbox is None:
        return
    rgb = np.random.default_rng(seed).integers(0, 255, (h, w, 3), dtype=np.uint8)
    intr = Intrinsics(50.0, 50.0, w / 2, h / 2)
    out, n_valid = prepare_instance(rgb, depth, mask, bbox, intr, np.random.default_rng(seed),
                                    n_pts=64, crop_size=16, max_window=440)
    assert 0 <= n_valid <= int((mask & (depth > 0)).sum())
    if out is None:
        assert n_valid < MIN_POINTS
        return
    assert out.points.shape == (64, 3) and np.isfinite(out.points).all()
    assert (out.points[:, 2] > 0).all()
    assert out.rgb.shape == (3, 16, 16) and np.isfinite(out.rgb).all()
    assert ((out.choose >= 0) & (out.choose < 256)).all()


# ---- RANSAC-Umeyama -----------------------------------------------------------------------------


def _assert_valid_fit(res, n: int) -> None:
    t = res.transform
    r = t.rotation
    assert np.isfinite(r).all() and np.isfinite(t.translation).all()
    assert np.isfinite(t.scale) and t.scale > 0
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-6)
    assert abs(np.linalg.det(r) - 1.0) < 1e-6
    assert 0.0 <= res.inlier_ratio <= 1.0 and res.inliers.shape == (n,)
    if not res.success:
        np.testing.assert_array_equal(r, np.eye(3))


coords = st.floats(-1e3, 1e3, allow_nan=False, width=64)


@st.composite
def correspondences(draw):
    n = draw(st.integers(0, 200))
    kind = draw(st.sampled_from(["random", "coincident", "collinear", "planar", "holes", "exact"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    scale = 10.0 ** draw(st.integers(-6, 3))
    src = rng.normal(size=(n, 3)) * scale
    tgt = rng.normal(size=(n, 3)) * scale
    if kind == "coincident":
        src[:] = draw(coords)
    elif kind == "collinear":
        src = np.outer(rng.normal(size=n), rng.normal(size=3))
    elif kind == "planar":
        src[:, 2] = 0.0
    elif kind == "holes" and n:
        bad = rng.random(n) < 0.3
        src[bad] = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    elif kind == "exact":
        q, r = np.linalg.qr(rng.normal(size=(3, 3)))
        q = q * np.sign(np.diag(r))
        if np.linalg.det(q) < 0:
            q[:, 0] *= -1.0
        tgt = 0.3 * src @ q.T + 1.0
    return src, tgt


@settings(FAST, max_examples=60)
@given(correspondences(), st.integers(0, 2**32 - 1))
def test_ransac_never_returns_a_non_rotation_or_nan(pair, seed):
    src, tgt = pair
    res = ransac_umeyama(src, tgt, np.random.default_rng(seed))
    _assert_valid_fit(res, src.shape[0])


@settings(FAST, max_examples=40)
@given(st.integers(3, 60), st.integers(0, 2**32 - 1))
def test_umeyama_of_random_sets_is_a_rotation(n, seed):
    rng = np.random.default_rng(seed)
    fit = umeyama(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)))
    np.testing.assert_allclose(fit.rotation @ fit.rotation.T, np.eye(3), atol=1e-8)
    assert abs(np.linalg.det(fit.rotation) - 1.0) < 1e-8
