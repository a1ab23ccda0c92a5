"""Detections from a segmenter-contract ONNX model, from pickles and from JSON files."""

import json
import pickle

import numpy as np
import pytest

from spdpose.detect.files import load_detections, rle_decode, rle_encode
from spdpose.detect.onnx_segmenter import OnnxSegmenter
from spdpose.errors import InputError
from spdpose.io.nocs_files import read_instance_mask
from spdpose.pipeline.preprocess import mask_bbox

from ..cli_runner import run_cli
from ..conftest import shared_data


def test_rle_round_trip_and_hand_example():
    # 3x2 mask, column-major: col0 = [0,1,1], col1 = [1,0,0] -> runs 1 bg, 3 fg, 2 bg
    m = np.array([[0, 1], [1, 0], [1, 0]], bool)
    assert rle_encode(m) == {"size": [3, 2], "counts": [1, 3, 2]}
    np.testing.assert_array_equal(rle_decode([3, 2], [1, 3, 2]), m)
    full = np.ones((2, 2), bool)
    assert rle_encode(full)["counts"] == [0, 4]
    rng = np.random.default_rng(0)
    r = rng.random((7, 9)) > 0.5
    np.testing.assert_array_equal(rle_decode(**rle_encode(r)), r)
    with pytest.raises(ValueError):
        rle_decode([2, 2], [1, 2])


def test_segmenter_detections(box_scene, scene_segmenter):
    from spdpose.io.images import read_rgb

    seg = OnnxSegmenter(scene_segmenter)
    dets = seg.detect(read_rgb(box_scene["rgb"]), score_threshold=0.5)
    ids = read_instance_mask(box_scene["mask"])
    assert [(d.instance_id, d.category, d.score) for d in dets] == [
        (1, "laptop", pytest.approx(0.95)), (2, "mug", pytest.approx(0.9)),
        (3, "can", pytest.approx(0.8))]
    for d in dets:
        np.testing.assert_array_equal(d.mask, ids == d.instance_id)
        assert d.bbox == mask_bbox(ids == d.instance_id)
    assert len(seg.detect(read_rgb(box_scene["rgb"]), score_threshold=0.85)) == 2
    assert len(seg.detect(read_rgb(box_scene["rgb"]), max_objects=1)) == 1


def test_predict_with_segmenter_equals_predict_with_masks(box_scene, scene_segmenter, tiny_model,
                                                         tmp_path):
    common = ["--model", tiny_model, "-o", "-", "--no-timings", "--seed", "2"]
    with_seg = run_cli("predict", box_scene["rgb"], box_scene["depth"], "--segmenter",
                       scene_segmenter, *common)
    assert with_seg.exit_code == 0, with_seg.stderr
    a = json.loads(with_seg.stdout)
    assert a["inputs"]["segmenter"]["name"] == "colour-test"
    # the same three instances from the mask file (instance 4 marked background)
    meta = tmp_path / "meta.txt"
    meta.write_text("1 5 a\n2 6 b\n3 4 c\n4 0 d\n")
    with_masks = run_cli("predict", box_scene["rgb"], box_scene["depth"], "--masks",
                         box_scene["mask"], "--meta", meta, *common)
    b = json.loads(with_masks.stdout)
    assert [o["instance_id"] for o in a["objects"]] == [1, 2, 3]
    for x, y in zip(a["objects"], b["objects"], strict=True):
        for key in ("category", "bbox", "n_points", "status", "sRT", "nocs_size"):
            assert x[key] == y[key], key


def test_detections_pickle_and_json(box_scene, tmp_path):
    ids = read_instance_mask(box_scene["mask"])
    masks = np.stack([ids == k for k in (1, 2)], axis=2)
    rois = np.array([mask_bbox(ids == k) for k in (1, 2)])
    pkl = tmp_path / "results_0000.pkl"
    pkl.write_bytes(pickle.dumps({"rois": rois, "class_ids": np.array([5, 6]),
                                  "scores": np.array([0.9, 0.4], np.float32), "masks": masks}))
    dets = load_detections(pkl, (480, 640), score_threshold=0.5)
    assert [(d.category, d.bbox) for d in dets] == [("laptop", tuple(rois[0]))]
    js = tmp_path / "dets.json"
    js.write_text(json.dumps({"detections": [
        {"category": "mug", "score": 0.7, "mask": rle_encode(ids == 2)},
        {"category": "laptop", "score": 0.9, "bbox": [1, 2, 30, 40], "mask": rle_encode(ids == 1)},
    ]}))
    dets = load_detections(js, (480, 640))
    assert [d.category for d in dets] == ["laptop", "mug"]
    assert dets[0].bbox == (2, 1, 40, 30) and dets[1].bbox == mask_bbox(ids == 2)
    res = run_cli("predict", box_scene["rgb"], box_scene["depth"], "--detections", pkl,
                  "--nocs-map", box_scene["coord"], "-o", "-", "--score-threshold", "0.3")
    assert res.exit_code == 0, res.stderr
    assert [o["category"] for o in json.loads(res.stdout)["objects"]] == ["laptop", "mug"]


def test_the_reference_mask_rcnn_detections_drive_predict():
    """SPD's published detections (a numpy 1.x pickle) on their REAL275 frame: every object is
    placed where the frame's ground truth has one of them.
    """
    folder = shared_data("real", "real275-scene5-0001")
    res = run_cli("predict", folder / "0001_color.png", folder / "0001_depth.png", "--camera",
                  "real275", "--detections", folder / "0001_mrcnn.pkl", "-o", "-")
    assert res.exit_code == 0, res.stderr
    objects = json.loads(res.stdout)["objects"]
    # rois, class ids 4 2 3 3 and scores > 0.99 as the pickle holds them
    assert [o["category"] for o in objects] == ["can", "bowl", "camera", "camera"]
    assert objects[1]["bbox"] == [333, 241, 408, 292]  # x1 y1 x2 y2 of roi (241, 333, 292, 408)
    assert all(o["status"] == "ok" for o in objects)
    truth = np.array([[0.088, 0.048, 1.130], [-0.196, -0.038, 1.304], [0.435, -0.111, 1.305],
                      [-0.081, -0.089, 1.349], [0.202, -0.139, 1.356], [-0.475, 0.032, 1.138]])
    for o in objects:  # the label pickle's translations (m); detection 1 is the bottle at row 3
        assert np.linalg.norm(truth - o["translation"], axis=1).min() < 0.04, o


class _Evil:
    def __reduce__(self):
        import os
        return (os.system, ("echo pwned > /dev/null",))


def test_detections_pickle_cannot_run_code(tmp_path):
    p = tmp_path / "evil.pkl"
    p.write_bytes(pickle.dumps({"rois": _Evil()}))
    with pytest.raises(InputError, match="refusing to unpickle posix.system"):
        load_detections(p, (4, 4))


@pytest.mark.parametrize("doc, message", [
    ({"detections": [{"category": "teapot", "mask": {"size": [480, 640], "counts": [307200]}}]},
     "unknown category 'teapot'"),
    ({"detections": [{"category": "mug"}]}, "needs a 'mask'"),
    ({"detections": [{"category": "mug", "mask": {"size": [4, 4], "counts": [16]}}]},
     "mask is 4x4"),
    ({"x": 1}, "expected"),
])
def test_bad_detections_json(tmp_path, doc, message):
    p = tmp_path / "d.json"
    p.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=message):
        load_detections(p, (480, 640))


def test_wrong_kind_of_model_for_segmenter(tiny_model, box_scene):
    res = run_cli("predict", box_scene["rgb"], box_scene["depth"], "--segmenter", tiny_model,
                  "--nocs-map", box_scene["coord"])
    assert res.exit_code == 2 and "not a segmenter: it is an spdpose 'deformnet' model" in res.stderr


def _with_metadata(src, dst, **entries):
    import onnx

    model = onnx.load(str(src))
    for key, value in entries.items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=key, value=value))
    onnx.save(model, str(dst))
    return dst


def test_segmenter_file_sets_the_default_score_threshold(box_scene, scene_segmenter, tiny_model,
                                                         tmp_path):
    # scores: laptop 0.95, mug 0.9, can 0.8; the file's own threshold 0.85 keeps two of them
    own = _with_metadata(scene_segmenter, tmp_path / "own.onnx",
                         **{"spdpose.score_threshold": "0.85"})
    assert OnnxSegmenter(own).default_score_threshold == 0.85
    assert OnnxSegmenter(scene_segmenter).default_score_threshold == 0.5  # the reference's
    common = ["--model", tiny_model, "-o", "-", "--no-timings", "--no-ply"]
    res = run_cli("predict", box_scene["rgb"], box_scene["depth"], "--segmenter", own, *common)
    assert res.exit_code == 0, res.stderr
    doc = json.loads(res.stdout)
    assert [o["category"] for o in doc["objects"]] == ["laptop", "mug"]
    assert doc["inputs"]["segmenter"]["score_threshold"] == 0.85
    # an explicit --score-threshold wins over the file's
    res = run_cli("predict", box_scene["rgb"], box_scene["depth"], "--segmenter", own,
                  "--score-threshold", "0.5", *common)
    doc = json.loads(res.stdout)
    assert [o["category"] for o in doc["objects"]] == ["laptop", "mug", "can"]
    assert doc["inputs"]["segmenter"]["score_threshold"] == 0.5


@pytest.mark.parametrize("value", ["high", "1.5", "nan", "-0.1"])
def test_malformed_score_threshold_metadata_is_refused(scene_segmenter, tiny_model, box_scene,
                                                       tmp_path, value):
    bad = _with_metadata(scene_segmenter, tmp_path / "bad.onnx",
                         **{"spdpose.score_threshold": value})
    res = run_cli("predict", box_scene["rgb"], box_scene["depth"], "--segmenter", bad,
                  "--model", tiny_model, "-o", tmp_path / "out")
    assert res.exit_code == 2
    assert str(bad) in res.stderr and "spdpose.score_threshold" in res.stderr
    assert not (tmp_path / "out").exists()
