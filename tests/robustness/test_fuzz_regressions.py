"""Inputs the fuzzers and probes found (benchmarks/fuzz_readers.py): each crashed, hung or blew
up memory before its fix, and must now give a documented InputError.

The byte strings are the fuzzers' findings as they came (first byte: the harness's variant).
"""

from __future__ import annotations

import base64
import json
import struct

import numpy as np
import pytest

from spdpose.detect.detection import detections_from_files
from spdpose.detect.files import load_detections
from spdpose.errors import InputError
from spdpose.io.images import read_depth, read_rgb
from spdpose.io.intrinsics import load_intrinsics
from spdpose.io.nocs_files import read_instance_mask
from spdpose.io.safe_pickle import load_pickle

# PNGs of 16x12 whose later chunk claims 3.3 GB, 3.6 GB and 4.3 GB (libFuzzer: out-of-memory,
# OpenCV 5.1 allocates a chunk's declared length); the third hides behind an IEND with data.
PNG_CHUNK_BOMBS = [
    "AIlQTkcNChoKAAAADUlIRFIAAAAQAAAADBAAAAAAHhy+HgAAAGBJRPxUGBl9wTERACESBMFZN3CKEEOIGARtFch5oitI"
    "vlthfinML4U5ViPVyUVhjtVIdXJRmGM1Up1cFOZYjVQnF4X5pTCPg0ilg8I89iCVDgrz2INUOijMYw9S6aAwvz5C8Rv1"
    "5dt1RscAAABJRU5ErkJggg==",
    "AIlQTkcNChoKAAAADUlIRFIAAAAQAAAADAgAAAAAToxiXQAAAD/LREFUCB1VwbERADAIA7E37D8yOAcckWR+Mj8ZgtEs"
    "GYLRLBmC0SwZgtEsmZ/MSUYhc5JRyJxkFDInGYXM7wHvuRQBJlIGM9cAAABJRU5ErkJggg==",
    "AIlQTkcNChoKAAAADUlIRFIAAAAQAAAADAgAAAAAToxiXQAAAD9JRU5ECB1VwbERADAIA7E37D8yOAdUkWR+Mj8ZgtEs"
    "GYLRLBmC0SwZgtEsmZ/MSUYhc5JRyJxkFDQnGYXM7wHvuRQBJqX5zP8AAABJRU5ErkJggg==",
]


@pytest.mark.parametrize("k", range(len(PNG_CHUNK_BOMBS)))
@pytest.mark.parametrize("reader", [read_instance_mask, read_rgb, read_depth])
def test_png_chunk_claiming_gigabytes_is_refused_before_decoding(tmp_path, k, reader):
    path = tmp_path / "m.png"
    path.write_bytes(base64.b64decode(PNG_CHUNK_BOMBS[k])[1:])
    with pytest.raises(InputError, match=r"truncated or corrupt PNG: a chunk extends past the end"
                       ) as err:
        reader(path)
    assert err.value.source == str(path)


def test_png_with_data_after_iend_still_reads(tmp_path):
    import cv2

    path = tmp_path / "c.png"
    cv2.imwrite(str(path), np.full((4, 5, 3), 7, np.uint8))
    path.write_bytes(path.read_bytes() + b"trailing bytes")
    assert read_rgb(path).shape == (4, 5, 3)


@pytest.mark.parametrize("header", [b"{'descr': '<f4',\n", b"{'descr': '<f4', 'shape': (3,\n",
                                    b"(((\n"])
def test_npy_with_a_broken_header(tmp_path, header):
    """hypothesis: numpy raised tokenize.TokenError from np.load."""
    data = b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header
    for name, reader in (("d.npy", read_depth), ("K.npy", load_intrinsics)):
        path = tmp_path / name
        path.write_bytes(data)
        with pytest.raises(InputError, match="not a readable .npy array") as err:
            reader(path)
        # the reason is words, not the repr of a tokenizer's (message, position) tuple
        assert "((" not in err.value.problem and "', (" not in err.value.problem


def test_npy_intrinsics_too_large_is_refused_unread(tmp_path):
    path = tmp_path / "K.npy"
    np.lib.format.open_memmap(path, mode="w+", dtype=np.float64, shape=(30000, 30000)).flush()
    with pytest.raises(InputError, match=r"camera matrix must be 3x3, got shape \(30000, 30000\)"):
        load_intrinsics(path)


@pytest.mark.parametrize("text, problem", [
    ('{"fx": 1%s, "fy": 1, "cx": 1, "cy": 1}' % ("0" * 400), "intrinsics fx is too large"),
    ('{"K": [[1%s, 0, 1], [0, 1, 1], [0, 0, 1]]}' % ("0" * 400), "camera matrix holds non-numeric"),
    ('{"intrinsic_matrix": [1%s, 0, 0, 0, 1, 0, 1, 1, 1]}' % ("0" * 400),
     "intrinsic_matrix holds non-numeric values"),
    ("[" * 50_000, "not valid JSON (nested too deeply)"),
])
def test_intrinsics_overflow_and_nesting(tmp_path, text, problem):
    """Probes: OverflowError and RecursionError escaped load_intrinsics."""
    path = tmp_path / "K.json"
    path.write_text(text)
    with pytest.raises(InputError, match=problem.replace("(", r"\(").replace(")", r"\)")):
        load_intrinsics(path)


@pytest.mark.parametrize("doc, problem", [
    ('[{"instance_id": Infinity, "category": "mug"}]', "instance id inf is not an integer"),
    ('[{"instance_id": 1.5, "category": "mug"}]', "instance id 1.5 is not an integer"),
    ('[{"instance_id": true, "category": "mug"}]', "instance id True is not an integer"),
    ('{"1_0": "mug"}', "instance id '1_0' is not an integer"),  # int() reads it as 10
    ('{"\u0661": "mug"}', "instance id '\u0661' is not an integer"),  # ARABIC-INDIC ONE
    ('[{"instance_id": 1, "category": "mug"}, {"instance_id": 1, "category": "can"}]',
     "instance id 1 appears twice"),
    ('{"1": {"category": "mug", "score": 1%s}}' % ("0" * 400), "score must be a number in"),
    ('{"1": {"category": "mug", "score": NaN}}', "score must be a number in"),
])
def test_labels_json_edge_values(tmp_path, doc, problem):
    import cv2

    mask = tmp_path / "m.png"
    cv2.imwrite(str(mask), np.where(np.arange(20)[:, None] < 5, 1, 255).astype(np.uint8)
                * np.ones((1, 20), np.uint8))
    labels = tmp_path / "labels.json"
    labels.write_text(doc)
    with pytest.raises(InputError, match=problem) as err:
        detections_from_files(mask, (20, 20), labels_path=labels)
    assert err.value.source == str(labels)


RLE = {"size": [12, 16], "counts": [0, 192]}


@pytest.mark.parametrize("item, problem", [
    ({"category": "mug", "mask": RLE, "instance_id": "abc"}, "instance_id must be an integer"),
    ({"category": "mug", "mask": RLE, "instance_id": None}, "instance_id must be an integer"),
    ({"category": "mug", "mask": {"size": [12, 16], "counts": [10**30]}}, "RLE counts are too large"),
    ({"category": "mug", "mask": {"size": [12, 16], "counts": [[96], [96]]}},
     "RLE counts must be a flat list"),
    ({"category": "mug", "mask": {"size": [12, 16], "counts": [200, -8]}}, "RLE counts sum to"),
    ({"category": "mug", "mask": {"size": "ab", "counts": [1]}}, "needs a size"),
    ({"category": "mug", "mask": {"size": [10**6, 10**6], "counts": [10**12]}},
     "mask is 1000000x1000000, the frame is 16x12"),
])
def test_detections_json_edge_values(tmp_path, item, problem):
    path = tmp_path / "d.json"
    path.write_text(json.dumps([item]))
    with pytest.raises(InputError, match=problem):
        load_detections(path, (12, 16))


@pytest.mark.parametrize("text", [
    '[{"category": "mug", "mask": {"size": [Infinity, 16], "counts": [1]}}]',
    '[{"category": "mug", "mask": ' + json.dumps(RLE) + ', "bbox": [0, 0, Infinity, 5]}]'])
def test_detections_json_infinities(tmp_path, text):
    """Probes: OverflowError escaped load_detections."""
    path = tmp_path / "d.json"
    path.write_text(text)
    with pytest.raises(InputError, match="detection 0: b"):
        load_detections(path, (12, 16))


@pytest.mark.parametrize("override, problem", [
    ({"rois": np.zeros(3)}, "cannot reshape"),
    ({"class_ids": ["a"]}, "could not convert string to float"),
    ({"scores": ["x"]}, "could not convert string to float"),
    ({"rois": np.full((1, 4), np.nan)}, "rois hold NaN or infinite values"),
    ({"class_ids": [np.nan]}, "class id nan is not an integer"),
    ({"class_ids": [1.5]}, "class id 1.5 is not an integer"),
    ({"class_ids": [7]}, "class id 7 is not one of 1..6"),
    ({"scores": [np.nan]}, "score nan is not a number in"),
])
def test_result_pickle_edge_values(tmp_path, override, problem):
    """Probes: ValueError escaped detections_from_pickle; NaN scores dropped the detection."""
    import pickle

    mask = np.zeros((12, 16, 1), bool)
    mask[2:6, 3:9] = True
    doc = {"rois": np.array([[2, 3, 6, 9]]), "class_ids": np.array([6]), "scores": np.array([0.9]),
           "masks": mask}
    doc.update(override)
    path = tmp_path / "r.pkl"
    path.write_bytes(pickle.dumps(doc))
    with pytest.raises(InputError, match=problem) as err:
        load_detections(path, (12, 16))
    assert err.value.source == str(path)


def test_result_pickle_roi_outside_the_image_is_clipped(tmp_path):
    import pickle

    mask = np.zeros((12, 16, 1), bool)
    mask[2:6, 3:9] = True
    doc = {"rois": np.array([[-5, 3, 60, 90]]), "class_ids": np.array([6]),
           "scores": np.array([0.9]), "masks": mask}
    path = tmp_path / "r.pkl"
    path.write_bytes(pickle.dumps(doc))
    (det,) = load_detections(path, (12, 16))
    assert det.bbox == (0, 3, 12, 16)


@pytest.mark.parametrize("payload, problem", [
    (b"\x80\x02c__builtin__\nbytearray\nJ\x00\x00\x00\x10\x85R.", r"bytearray\(268435456\)"),
    (b"\x80\x02c__builtin__\nbytes\nJ\x00\x00\x00\x10\x85R.", r"bytes\(268435456\)"),
    (b"\x80\x02cnumpy.core.multiarray\n_reconstruct\ncnumpy\nndarray\nJ\x00\x00\x00\x10\x85U\x01O"
     b"\x87R.", r"numpy _reconstruct of shape \(268435456,\)"),
    (b"\x80\x04]r" + struct.pack("<I", 2**31) + b".", "memo index 2147483648 is larger than the file"),
    (b"(I1\np99999999999\n.", "memo index 99999999999 is larger than the file"),
])
def test_pickles_that_allocate_out_of_nothing(tmp_path, payload, problem):
    path = tmp_path / "x.pkl"
    path.write_bytes(payload)
    with pytest.raises(InputError, match=f"refusing to unpickle.*{problem}"):
        load_pickle(path)


@pytest.mark.parametrize("protocol", range(6))
def test_restricted_unpickler_still_reads_numpy_at_every_protocol(tmp_path, protocol):
    import collections
    import pickle

    doc = {"masks": np.zeros((4, 5, 2), bool), "empty": np.zeros((0, 3)),
           "obj": np.array([1, "a"], dtype=object), "scalar": np.float32(2.5),
           "bytes": bytearray(b"ab"), "od": collections.OrderedDict(a=1), "set": {1, 2}}
    path = tmp_path / "x.pkl"
    path.write_bytes(pickle.dumps(doc, protocol=protocol))
    back = load_pickle(path)
    assert back["masks"].shape == (4, 5, 2) and back["empty"].shape == (0, 3)
    assert back["obj"].tolist() == [1, "a"] and back["scalar"] == np.float32(2.5)
    assert back["bytes"] == bytearray(b"ab") and back["set"] == {1, 2}


def test_oversized_model_file_is_refused_before_reading(tmp_path):
    # a sparse file: 2 GiB + 1 byte on disk costs nothing, and reading it whole would
    from spdpose.errors import InputError
    from spdpose.runtime.onnx_session import MAX_MODEL_BYTES, open_model

    big = tmp_path / "big.onnx"
    with big.open("wb") as fh:
        fh.truncate(MAX_MODEL_BYTES + 1)
    with pytest.raises(InputError, match="larger than the 2 GiB"):
        open_model(big, "deformnet", "DeformNet")


@pytest.mark.parametrize("kind", ["frame document", "results.jsonl line", "ground-truth label"])
def test_evaluation_files_nested_too_deeply(tmp_path, kind):
    """Found in stop 9: RecursionError escaped the evaluation readers (spdpose evaluate)."""
    from spdpose.evaluation.readers import read_ground_truth, read_predictions

    deep = "[" * 50_000
    if kind == "frame document":
        path, reader = tmp_path / "0000.json", read_predictions
        path.write_text(deep)
        where = str(path)
    elif kind == "results.jsonl line":
        path, reader = tmp_path / "results.jsonl", read_predictions
        path.write_text("\n" + deep + "\n")
        where = f"{path}:2"
    else:
        path, reader = tmp_path / "0000_label.json", read_ground_truth
        path.write_text(deep)
        where = str(path)
    with pytest.raises(InputError, match=r"not valid JSON \(nested too deeply\)") as err:
        reader(path if kind != "ground-truth label" else tmp_path)
    assert err.value.source == where


def test_priors_that_are_not_npy_never_get_numpys_unpickling_advice(tmp_path):
    """Found in stop 9: a priors file of other bytes was reported with numpy's advice to load it
    with allow_pickle; the priors and the shape collection now go through load_npy."""
    from spdpose.train.export import load_priors

    path = tmp_path / "priors.npy"
    path.write_bytes(b"\x00garbage")
    with pytest.raises(InputError, match=r"not a \.npy array \(no NUMPY header\)") as err:
        load_priors(path, 6, 1024)
    assert "pickle" not in str(err.value)
    np.save(path, np.zeros((6, 10, 3)))
    with pytest.raises(InputError, match=r"priors have shape \(6, 10, 3\), expected \(6, 1024, 3\)"):
        load_priors(path, 6, 1024)
    good = np.random.default_rng(0).uniform(-0.4, 0.4, (6, 1024, 3))
    np.save(path, good)
    loaded = load_priors(path, 6, 1024)
    assert loaded.dtype == np.float32 and np.array_equal(loaded, good.astype(np.float32))
