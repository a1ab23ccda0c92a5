import json
import pickle

import cv2
import jsonschema
import numpy as np
import pytest

from spdpose.io.results import frame_schema

from ..cli_runner import run_cli
from .conftest import frame_document, object_entry, write_scene_set
from .synthetic import srt

COLUMNS = ("3D25", "3D50", "3D75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm")


def _json(result):
    assert result.exit_code == 0, result.stderr
    return json.loads(result.stdout)


def test_fixture_documents_follow_the_schema(tmp_path, scenes):
    pred, gt = write_scene_set(tmp_path, scenes)
    files = sorted(pred.glob("*.json"))
    # one prediction document and one label per scene, named by the scene
    assert [f.stem for f in files] == sorted(scenes) == [f"{i:04d}" for i in range(6)]
    assert sorted(f.name for f in gt.glob("*_label.json")) == [f"{s}_label.json" for s in scenes]
    schema = frame_schema()
    for f in files:
        doc = json.loads(f.read_text())
        jsonschema.validate(doc, schema)
        objs = scenes[f.stem]
        assert len(doc["objects"]) == len(objs) == 8
        for k, (got, want) in enumerate(zip(doc["objects"], objs, strict=True)):
            assert got["category"] == want["category"]
            assert got["score"] == pytest.approx(0.5 + 0.05 * k)
            np.testing.assert_allclose(got["sRT"], want["sRT"], atol=1e-12)
    # the validation bites: the same document with an unknown status is refused
    doc["objects"][0]["status"] = "great"
    with pytest.raises(jsonschema.ValidationError, match="great"):
        jsonschema.validate(doc, schema)


@pytest.mark.parametrize("mode", ["legacy", "fixed", "exact"])
def test_perfect_predictions_score_100(tmp_path, scenes, mode):
    pred, gt = write_scene_set(tmp_path, scenes)
    doc = _json(run_cli("evaluate", pred, gt, "--iou", mode, "--json", "-", "--quiet"))
    assert doc["iou_mode"] == mode
    assert doc["n_frames"] == len(scenes)
    for col in COLUMNS:
        assert doc["mAP"][col] == pytest.approx(100.0), col
        for cat, row in doc["per_category"].items():
            assert row[col] is None or row[col] == pytest.approx(100.0), (cat, col)


def test_three_cm_shift_kills_2cm_keeps_5cm(tmp_path, scenes):
    pred, gt = write_scene_set(tmp_path, scenes, shift_m=(0.03, 0.0, 0.0), jsonl=True)
    doc = _json(run_cli("evaluate", pred, gt, "--json", "-", "-q"))
    for col in ("5deg2cm", "10deg2cm"):
        assert doc["mAP"][col] == 0.0
    for col in ("5deg5cm", "10deg5cm"):
        assert doc["mAP"][col] == pytest.approx(100.0)


def test_table_json_file_and_plot(tmp_path, scenes):
    pred, gt = write_scene_set(tmp_path, scenes)
    out, png = tmp_path / "m.json", tmp_path / "curves.png"
    result = run_cli("evaluate", pred, gt, "--json", out, "--plot", png, "--accuracy")
    assert result.exit_code == 0, result.stderr
    assert "IoU mode 'fixed'" in result.stderr and "mAP" in result.stderr
    assert "accuracy" in result.stderr
    # Rich lays the table out in 80 columns here (stderr is not a terminal): every header
    # whole, the thresholds with a degree sign on screen and their JSON names in the file
    lines = result.stderr.splitlines()
    header = next(line for line in lines if "category" in line)
    for col in ("GT", "3D25", "3D50", "3D75", "5°2cm", "5°5cm", "10°2cm", "10°5cm"):
        assert f" {col} " in header, (col, header)
    messages = [line for line in lines if line.startswith("wrote ") or "evaluated in" in line]
    assert max(len(line) for line in lines if line not in messages) <= 80
    # ... while each message is one line, however long its path
    assert f"wrote {out}" in messages and f"wrote {png}" in messages
    doc = json.loads(out.read_text())
    assert set(doc["mAP"]) == set(COLUMNS)
    assert len(doc["curves"]["iou"]["ap"]["mAP"]) == 101
    assert len(doc["curves"]["rotation"]["thresholds_deg"]) == 61
    assert len(doc["curves"]["translation"]["thresholds_cm"]) == 21
    img = cv2.imread(str(png))
    assert img is not None and img.shape[1] > 1000


def test_missing_frames_are_reported(tmp_path, scenes):
    pred, gt = write_scene_set(tmp_path, scenes)
    (pred / "0000.json").unlink()
    (pred / "9999.json").write_text(json.dumps(frame_document("9999", [])))
    result = run_cli("evaluate", pred, gt, "--json", "-")
    doc = _json(result)
    assert doc["n_frames"] == len(scenes) - 1
    assert doc["frames_without_predictions"] == ["0000"]
    assert doc["frames_without_ground_truth"] == ["9999"]
    assert "0000" in result.stderr and "9999" in result.stderr


def _result_pickle(path, gt_ids, gt_rts, gt_sizes, pred_ids, pred_rts, pred_sizes, scores):
    path.write_bytes(pickle.dumps({
        "gt_class_ids": np.array(gt_ids, np.int32), "gt_RTs": np.array(gt_rts, np.float32),
        "gt_scales": np.array(gt_sizes), "gt_handle_visibility": np.ones(len(gt_ids)),
        "pred_class_ids": np.array(pred_ids), "pred_scores": np.array(scores, np.float32),
        "pred_RTs": np.array(pred_rts), "pred_scales": np.array(pred_sizes),
        "gt_bboxes": np.zeros((len(gt_ids), 4), np.int32)}))


def test_reference_result_pickles(tmp_path):
    a = srt(0.2, np.eye(3), [0, 0, 1.0])
    b = srt(0.2, np.eye(3), [0.4, 0, 1.0])  # 20 cm gap: legacy 0.67, fixed 0
    _result_pickle(tmp_path / "results_real_test_scene_1_0000.pkl", [3], [a], [[1, 1, 1]],
                   [3], [b], [[1, 1, 1]], [0.9])
    legacy = _json(run_cli("evaluate", tmp_path, "--iou", "legacy", "--json", "-", "-q"))
    fixed = _json(run_cli("evaluate", tmp_path, "--json", "-", "-q"))
    assert legacy["per_category"]["camera"]["3D50"] == pytest.approx(100.0)
    assert legacy["per_category"]["camera"]["3D75"] == 0.0
    assert fixed["per_category"]["camera"]["3D25"] == 0.0


def test_nocs_label_pickles(tmp_path):
    gt_dir, pred_dir = tmp_path / "Real" / "test", tmp_path / "pred"
    (gt_dir / "scene_1").mkdir(parents=True)
    (pred_dir / "scene_1").mkdir(parents=True)
    m = srt(0.25, np.eye(3), [0, 0, 1.0])
    (gt_dir / "scene_1" / "0000_label.pkl").write_bytes(pickle.dumps({
        "class_ids": np.array([2]), "size": np.array([[0.9, 0.4, 0.9]]),
        "poses": m[None].astype(np.float32), "handle_visibility": np.array([1]),
        "model_list": ["bowl_x"], "bboxes": np.zeros((1, 4), np.int32)}))
    doc = frame_document("0000", [object_entry("bowl", m, [0.9, 0.4, 0.9])])
    (pred_dir / "scene_1" / "0000.json").write_text(json.dumps(doc))
    out = _json(run_cli("evaluate", pred_dir, gt_dir, "--json", "-", "-q"))
    assert out["per_category"]["bowl"]["3D75"] == pytest.approx(100.0)
    assert out["categories_in_mean"] == ["bowl"]


def test_malicious_ground_truth_pickle_exit_2(tmp_path):
    import os

    class Evil:
        def __reduce__(self):
            return (os.system, ("true",))

    gt, pred = tmp_path / "gt", tmp_path / "pred"
    gt.mkdir()
    pred.mkdir()
    (gt / "0000_label.pkl").write_bytes(pickle.dumps({"class_ids": Evil()}))
    (pred / "0000.json").write_text(json.dumps(frame_document("0000", [])))
    result = run_cli("evaluate", pred, gt)
    assert result.exit_code == 2
    assert "posix.system" in result.stderr or "os.system" in result.stderr
    assert "0000_label.pkl" in result.stderr


@pytest.fixture
def one_frame(tmp_path, scenes):
    return write_scene_set(tmp_path, {"0000": scenes["0000"]})


def _exit2(*args, expect):
    result = run_cli("evaluate", *args)
    assert result.exit_code == 2, result.stderr
    assert expect in result.stderr
    assert "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_empty_folder(tmp_path, one_frame):
    pred, gt = one_frame
    empty = tmp_path / "empty"
    empty.mkdir()
    _exit2(empty, gt, expect="empty")
    _exit2(pred, empty, expect="empty")


def test_not_an_spdpose_document(one_frame):
    pred, gt = one_frame
    (pred / "0000.json").write_text(json.dumps({"fx": 500.0, "fy": 500.0}))
    _exit2(pred, gt, expect="not an spdpose frame document")


def test_category_outside_the_six(one_frame):
    pred, gt = one_frame
    doc = json.loads((pred / "0000.json").read_text())
    doc["objects"][0]["category"] = "teapot"
    (pred / "0000.json").write_text(json.dumps(doc))
    _exit2(pred, gt, expect="teapot")
    label = json.loads((gt / "0000_label.json").read_text())
    label["instances"][0]["class_id"] = 9
    (gt / "0000_label.json").write_text(json.dumps(label))
    (pred / "0000.json").write_text(json.dumps(frame_document("0000", [])))
    _exit2(pred, gt, expect="class id 9")


def test_no_frame_in_common(one_frame):
    pred, gt = one_frame
    (pred / "0000.json").rename(pred / "0001.json")
    _exit2(pred, gt, expect="no frame in common")


def test_bad_options(one_frame):
    pred, gt = one_frame
    _exit2(pred, gt, "--iou", "bogus", expect="--iou")
    _exit2(pred, expect="no ground truth")
