import cv2
import numpy as np
import pytest

from spdpose.errors import InputError
from spdpose.io.images import decode_camera25_depth, read_depth, read_rgb

from ..conftest import shared_data


def test_uint16_depth_mm_and_other_scales(tmp_path):
    d = np.array([[0, 1000], [1500, 65535]], np.uint16)
    p = tmp_path / "d.png"
    cv2.imwrite(str(p), d)
    out = read_depth(p)
    np.testing.assert_allclose(out.metres, [[0, 1.0], [1.5, 65.535]])
    assert out.encoding == "uint16"
    np.testing.assert_allclose(read_depth(p, 5000.0).metres, d / 5000.0)


def test_camera25_encoded_depth(tmp_path):
    mm = np.array([[0, 700], [1234, 32001]], np.int32)
    img = np.zeros((2, 2, 3), np.uint8)
    img[:, :, 1] = mm // 256
    img[:, :, 2] = mm % 256
    np.testing.assert_array_equal(decode_camera25_depth(img), [[0, 700], [1234, 0]])
    p = tmp_path / "enc.png"
    cv2.imwrite(str(p), img)
    out = read_depth(p)
    assert out.encoding == "camera25"
    np.testing.assert_allclose(out.metres, [[0, 0.7], [1.234, 0]])


def test_npy_float_metres_with_nan_holes(tmp_path):
    d = np.array([[0.5, np.nan], [np.inf, 1.25]], np.float32)
    np.save(tmp_path / "d.npy", d)
    out = read_depth(tmp_path / "d.npy")
    np.testing.assert_allclose(out.metres, [[0.5, 0], [0, 1.25]])


def test_npy_object_array_is_refused(tmp_path):
    np.save(tmp_path / "o.npy", np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(InputError, match="o.npy"):
        read_depth(tmp_path / "o.npy")


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: np.full((4, 4), 100, np.uint8), "8-bit depth"),
        (lambda: np.zeros((4, 4), np.uint16), "no valid pixels"),
        (lambda: np.full((4, 4, 3), 200, np.uint8), "8-bit colour image given as depth"),
    ],
)
def test_bad_depth_images(tmp_path, make, message):
    p = tmp_path / "bad depth.png"
    cv2.imwrite(str(p), make())
    with pytest.raises(InputError, match=message) as err:
        read_depth(p)
    assert str(p) in str(err.value)


def test_negative_float_depth(tmp_path):
    np.save(tmp_path / "n.npy", np.full((3, 3), -1.0))
    with pytest.raises(InputError, match="negative"):
        read_depth(tmp_path / "n.npy")


def test_implausible_median_depth_warns(tmp_path):
    p = tmp_path / "d.png"
    cv2.imwrite(str(p), np.full((4, 4), 800, np.uint16))
    assert read_depth(p).warnings == []
    assert "--depth-scale" in read_depth(p, 1.0).warnings[0]


def test_rgb_conversions(tmp_path):
    bgr = np.zeros((3, 4, 3), np.uint8)
    bgr[..., 0] = 200  # blue in OpenCV order
    cv2.imwrite(str(tmp_path / "c.png"), bgr)
    assert read_rgb(tmp_path / "c.png")[0, 0].tolist() == [0, 0, 200]
    cv2.imwrite(str(tmp_path / "g.png"), np.full((3, 4), 7, np.uint8))
    assert read_rgb(tmp_path / "g.png").shape == (3, 4, 3)
    bgra = np.dstack([bgr, np.full((3, 4), 255, np.uint8)])
    cv2.imwrite(str(tmp_path / "a.png"), bgra)
    assert read_rgb(tmp_path / "a.png")[0, 0].tolist() == [0, 0, 200]
    warnings = []
    cv2.imwrite(str(tmp_path / "w.png"), np.full((3, 4, 3), 65535, np.uint16))
    assert read_rgb(tmp_path / "w.png", warnings)[0, 0].tolist() == [255, 255, 255]
    assert "16-bit" in warnings[0]


def test_unreadable_images(tmp_path):
    (tmp_path / "e.png").write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        read_rgb(tmp_path / "e.png")
    (tmp_path / "t.png").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00\x00")
    with pytest.raises(InputError, match="not a readable"):
        read_rgb(tmp_path / "t.png")
    with pytest.raises(InputError, match="not found"):
        read_depth(tmp_path / "missing.png")


def test_non_ascii_path(tmp_path):
    p = tmp_path / "tête à tête" / "d é.png"
    p.parent.mkdir()
    ok, buf = cv2.imencode(".png", np.full((2, 2), 900, np.uint16))
    p.write_bytes(buf.tobytes())
    assert read_depth(p).metres[0, 0] == pytest.approx(0.9)


def test_real_frames_read():
    folder = shared_data("real", "real275-cppf-demo")
    rgb = read_rgb(folder / "0000_color.png")
    depth = read_depth(folder / "0000_depth.png")
    assert rgb.shape == (480, 640, 3) and depth.metres.shape == (480, 640)
    assert 0.3 < np.median(depth.metres[depth.metres > 0]) < 2.0
    ps = shared_data("real", "primesense-open3d")
    assert read_rgb(ps / "color" / "00000.jpg").shape == (480, 640, 3)
    assert read_depth(ps / "depth" / "00000.png").encoding == "uint16"
