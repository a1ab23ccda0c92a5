"""int8 quantisation of DeformNet files (``spdpose export quantize``, ``--quantize int8``)."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest

from spdpose.errors import InputError
from spdpose.models.quantize import quantize_deformnet
from spdpose.pipeline.deformnet import DeformNetSession

from ..cli_runner import run_cli
from ..onnx_models import build_tiny_deformnet


@pytest.fixture(scope="module")
def quantised(tiny_model, tmp_path_factory):
    out = tmp_path_factory.mktemp("int8") / "tiny_int8.onnx"
    report = quantize_deformnet(tiny_model, out, frames=2, scope="all", op_types=("MatMul",))
    return report


def test_int8_file_is_a_deformnet_with_provenance(quantised, tiny_model):
    assert quantised.path.is_file() and quantised.calibration_instances > 0
    model = onnx.load(str(quantised.path))
    ops = {n.op_type for n in model.graph.node}
    assert {"QuantizeLinear", "DequantizeLinear"} <= ops
    meta = {p.key: p.value for p in model.metadata_props}
    info = json.loads(meta["spdpose.quantized"])
    assert info["frames"] == 2 and info["from"] == tiny_model.name
    assert meta["spdpose.name"].endswith("-int8")
    session = DeformNetSession(quantised.path)
    ref = DeformNetSession(tiny_model)
    np.testing.assert_array_equal(session.priors, ref.priors)
    rng = np.random.default_rng(0)
    points = (rng.normal(0, 0.05, (2, ref.n_pts, 3)) + [0, 0, 0.8]).astype(np.float32)
    img = rng.normal(0, 1, (2, 3, ref.crop_size, ref.crop_size)).astype(np.float32)
    choose = rng.integers(0, ref.crop_size**2, (2, ref.n_pts))
    cat = np.array([0, 5])
    a, b = ref.run(points, img, choose, cat), session.run(points, img, choose, cat)
    assert np.isfinite(b.nocs).all()
    np.testing.assert_allclose(b.shape, a.shape, atol=1e-6)  # deltas are not quantised here
    assert np.abs(b.nocs - a.nocs).max() < 0.1  # close, not equal: the MatMul is int8


def test_quantising_twice_or_another_kind_is_refused(quantised, tiny_model, tmp_path):
    with pytest.raises(InputError, match="already quantised"):
        quantize_deformnet(quantised.path, tmp_path / "again.onnx", frames=1)
    seg = build_tiny_deformnet(tmp_path / "seg.onnx", kind="segmenter")
    with pytest.raises(InputError, match="not a DeformNet"):
        quantize_deformnet(seg, tmp_path / "x.onnx", frames=1)
    with pytest.raises(InputError, match="--calibration"):
        quantize_deformnet(seg, tmp_path / "x.onnx", frames=1, method="magic")
    with pytest.raises(InputError, match="no Conv/MatMul/Gemm node in int8 scope 'backbone'"):
        quantize_deformnet(tiny_model, tmp_path / "x.onnx", frames=1)


def test_export_quantize_command(tiny_model, tmp_path):
    out = tmp_path / "q.onnx"
    res = run_cli("export", "quantize", tiny_model, "-o", out, "--calibration-frames", "1",
                  "--int8-scope", "all")
    assert res.exit_code == 0, res.stderr
    text = " ".join(res.stderr.split())
    assert out.is_file() and "int8" in text and "spdpose bench --model" in text
    res = run_cli("export", "quantize", tmp_path / "none.onnx", "-o", out)
    assert res.exit_code == 2
