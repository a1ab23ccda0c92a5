import cv2
import numpy as np
import pytest

from spdpose.errors import InputError
from spdpose.io.nocs_files import (
    decode_nocs_map,
    encode_nocs_map,
    instance_ids,
    read_instance_mask,
    read_meta,
    read_nocs_map,
)


def test_nocs_map_decoding_rule():
    # one pixel: R=255, G=0, B=51 in RGB -> x=1-0.5, y=0-0.5, z=(1-0.2)-0.5
    bgr = np.array([[[51, 0, 255]]], np.uint8)
    np.testing.assert_allclose(decode_nocs_map(bgr)[0, 0], [0.5, -0.5, 0.3])


def test_nocs_map_round_trip_within_quantisation(tmp_path):
    rng = np.random.default_rng(0)
    coords = rng.uniform(-0.5, 0.5, size=(5, 6, 3))
    p = tmp_path / "c.png"
    cv2.imwrite(str(p), encode_nocs_map(coords))
    assert np.abs(read_nocs_map(p) - coords).max() <= 0.5 / 255 + 1e-12


def test_mask_id_in_red_channel(tmp_path):
    m = np.full((3, 3, 3), 255, np.uint8)
    m[0, 0, 2] = 4
    m[1, 1, 2] = 7
    m[2, 2, 0] = 9  # blue channel is ignored
    cv2.imwrite(str(tmp_path / "m.png"), m)
    ids = read_instance_mask(tmp_path / "m.png")
    assert instance_ids(ids) == [4, 7]
    cv2.imwrite(str(tmp_path / "g.png"), np.array([[0, 3], [255, 3]], np.uint8))
    assert instance_ids(read_instance_mask(tmp_path / "g.png")) == [3]


def test_meta_real_and_camera_lines(tmp_path):
    p = tmp_path / "m.txt"
    p.write_text("1 6 mug2_scene3_norm\n2 0 02876657 1a7ba1f4c892e2da30711cdbdbc73924\n\n"
                 "3 4 02946921 d44cec47dbdead7ca46192d8b5f3b4e8\n")
    e = read_meta(p)
    assert [(x.instance_id, x.class_id, x.synset, x.model_id) for x in e] == [
        (1, 6, None, "mug2_scene3_norm"), (2, 0, "02876657", "1a7ba1f4c892e2da30711cdbdbc73924"),
        (3, 4, "02946921", "d44cec47dbdead7ca46192d8b5f3b4e8")]


@pytest.mark.parametrize("text, message", [
    ("1 9 x\n", "class id 9"), ("a 1 x\n", "must be integers"), ("1 1\n", "got 2 fields"),
    ("1 1 a\n1 2 b\n", "appears twice"), ("\n", "lists no instances"),
])
def test_bad_meta(tmp_path, text, message):
    p = tmp_path / "m.txt"
    p.write_text(text)
    with pytest.raises(InputError, match=message):
        read_meta(p)
