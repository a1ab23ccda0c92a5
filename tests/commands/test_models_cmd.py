import json

import pytest

from spdpose.errors import InputError
from spdpose.models.info import inspect_model

from ..cli_runner import run_cli


def test_tiny_model_facts(tiny_model):
    info = inspect_model(tiny_model)
    assert info.kind == "deformnet" and info.name == "tiny-test" and info.opset == 18
    assert info.sizes == {"crop_size": 32, "n_pts": 128, "nv_prior": 64}
    # one MatMul (1, 128, 3) x (1, 3, 64): 128 * 64 * 3 multiply-adds
    assert info.gflop == pytest.approx(2 * 128 * 64 * 3 / 1e9)
    # the deformation table D (6 x 64 x 3) plus 11 scalars and small index constants
    assert 6 * 64 * 3 <= info.n_params < 6 * 64 * 3 + 20
    assert "<" in info.metadata["spdpose.priors"]  # bulky entries are summarised


def test_models_command(tiny_model):
    res = run_cli("models", tiny_model, "--json")
    assert res.exit_code == 0
    doc = json.loads(res.stdout)[0]
    assert doc["kind"] == "deformnet" and doc["categories"][0] == "bottle"
    res = run_cli("models", tiny_model)
    assert res.exit_code == 0 and "GFLOP per instance" in res.stdout
    res = run_cli("models")
    assert res.exit_code == 0


def test_bundled_list_fits_80_columns():
    # CliRunner's output is not a terminal, so Rich lays the table out in 80 columns: every
    # bundled file's name, kind and cost must be whole there, not cut to "deformnet_lite.o…".
    from spdpose.models import bundled_models

    res = run_cli("models")
    assert res.exit_code == 0
    lines = res.stdout.splitlines()
    assert max(len(line) for line in lines) <= 80
    for path in bundled_models():
        info = inspect_model(path)
        row = next(line for line in lines if f" {path.name} " in line)
        assert f" {info.kind} " in row and f"{info.n_params / 1e6:.2f} M" in row
        unit = "frame" if info.kind == "segmenter-rgbd" else "instance"
        assert f"{info.gflop:.2f} per {unit}" in row


def test_not_a_model(tmp_path):
    p = tmp_path / "x.onnx"
    p.write_bytes(b"\x00garbage")
    with pytest.raises(InputError, match="not an ONNX model"):
        inspect_model(p)
    res = run_cli("models", p)
    assert res.exit_code == 2 and str(p) in res.stderr


def test_set_model_metadata_keeps_other_entries_and_refuses_a_non_model(tiny_model, tmp_path):
    import shutil

    from spdpose.models.info import set_model_metadata

    copy = tmp_path / "m.onnx"
    shutil.copy(tiny_model, copy)
    set_model_metadata(copy, {"spdpose.name": "renamed", "spdpose.extra": "1"})
    meta = inspect_model(copy).metadata
    assert meta["spdpose.name"] == "renamed" and meta["spdpose.extra"] == "1"
    assert meta["spdpose.kind"] == "deformnet"  # entries not named are kept
    bad = tmp_path / "x.onnx"
    bad.write_bytes(b"\x00garbage")
    with pytest.raises(InputError, match="not an ONNX model"):
        set_model_metadata(bad, {"spdpose.name": "x"})
    assert bad.read_bytes() == b"\x00garbage"
    with pytest.raises(InputError, match="model file not found"):
        set_model_metadata(tmp_path / "missing.onnx", {"spdpose.name": "x"})


def test_a_trained_file_shows_its_training_record():
    # The bundled DeformNet's spdpose.training, read here straight from the ONNX metadata,
    # appears whole in --json and summarised in the table.
    import onnx

    from spdpose.models import default_deformnet

    path = default_deformnet()
    raw = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
    record = json.loads(raw["spdpose.training"])
    res = run_cli("models", path, "--json")
    assert res.exit_code == 0
    assert json.loads(res.stdout)[0]["training"] == record
    res = run_cli("models", path)
    row = next(line for line in res.stdout.splitlines() if "trained" in line)
    assert f"{record['steps']:,} steps" in row and f"{record['samples_seen']:,} samples" in row
    assert f"{record['train_seconds'] / 3600:.1f} h of training" in row


def test_training_summary_reads_both_trainers_key_names(tiny_model):
    from dataclasses import replace

    info = inspect_model(tiny_model)
    assert info.training == {} and info.training_summary() is None
    seg = replace(info, training={"step": 54000, "samples": 432000, "seconds": 14634.0})
    assert seg.training_summary() == "54,000 steps, 432,000 samples, 4.1 h of training"
    grown = replace(info, training={"steps": 20, "samples_seen": 320, "train_seconds": 36.0,
                                    "grown_from": {"step": 7, "config": {}, "seed": 0}})
    assert grown.training_summary() == ("20 steps, 320 samples, 0.0 h of training, "
                                        "backbone grown at step 7")


def _tiny_rgbd_segmenter(path):
    """The RGB-D segmenter contract's shape: (1, 5, h, w) in, class and boundary logits out,
    each a single 1x1 convolution.
    """
    import numpy as np
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    graph = helper.make_graph(
        [helper.make_node("Conv", ["x", "wc"], ["classes"]),
         helper.make_node("Conv", ["x", "wb"], ["boundary"])], "tiny",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 5, "h", "w"])],
        [helper.make_tensor_value_info("classes", TensorProto.FLOAT, [1, 7, "h", "w"]),
         helper.make_tensor_value_info("boundary", TensorProto.FLOAT, [1, 1, "h", "w"])],
        [numpy_helper.from_array(rng.normal(size=(7, 5, 1, 1)).astype(np.float32), "wc"),
         numpy_helper.from_array(rng.normal(size=(1, 5, 1, 1)).astype(np.float32), "wb")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    for k, v in {"spdpose.kind": "segmenter-rgbd", "spdpose.contract": "1",
                 "spdpose.categories": json.dumps(["bottle", "bowl", "camera", "can", "laptop",
                                                   "mug"]),
                 "spdpose.input_scale": "0.5", "spdpose.stride": "16"}.items():
        model.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
    onnx.save(model, str(path))
    return path


def test_json_labels_the_segmenters_gflop_per_frame(tmp_path, tiny_model):
    path = _tiny_rgbd_segmenter(tmp_path / "seg.onnx")
    docs = []
    for model in (path, tiny_model):
        res = run_cli("models", model, "--json")
        assert res.exit_code == 0, res.stderr
        docs += json.loads(res.stdout)
    seg, deformnet = docs
    # a 640x480 frame at input scale 0.5: 240 x 320 pixels, 5 inputs to 7 + 1 outputs each
    assert seg["gflop_per_frame"] == pytest.approx(2 * 240 * 320 * 5 * (7 + 1) / 1e9)
    assert "gflop_per_instance" not in seg
    assert deformnet["gflop_per_instance"] == pytest.approx(2 * 128 * 64 * 3 / 1e9)
    assert "gflop_per_frame" not in deformnet
