"""The shared verified ONNX export: what it writes, and that a failed check writes nothing."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnxruntime = pytest.importorskip("onnxruntime")

from spdpose.errors import InputError  # noqa: E402
from spdpose.train.onnx_export import export_verified  # noqa: E402


class _Affine(torch.nn.Module):
    """y = x W + b, and a second output 2y, with fixed weights."""

    def __init__(self):
        super().__init__()
        g = torch.Generator().manual_seed(0)
        self.w = torch.nn.Parameter(torch.randn(4, 3, generator=g))
        self.b = torch.nn.Parameter(torch.randn(3, generator=g))

    def forward(self, x):
        y = x @ self.w + self.b
        return y, 2.0 * y


def _inputs(batch, seed):
    return (np.random.default_rng(seed).normal(0, 1, (batch, 4)).astype(np.float32),)


def _export(net, out, **kw):
    return export_verified(net, out, _inputs(2, 0), _inputs(5, 1), input_names=["x"],
                           output_names=["y", "y2"], dynamic_axes={"x": {0: "B"}, "y": {0: "B"},
                                                                   "y2": {0: "B"}},
                           metadata={"spdpose.kind": "test", "spdpose.name": "affine"}, **kw)


def test_export_writes_metadata_and_matches_an_independent_computation(tmp_path):
    net = _Affine()
    out = tmp_path / "affine.onnx"
    diffs = _export(net, out)
    assert len(diffs) == 2 and max(diffs) < 1e-5
    sess = onnxruntime.InferenceSession(str(out), providers=["CPUExecutionProvider"])
    meta = sess.get_modelmeta().custom_metadata_map
    assert meta["spdpose.kind"] == "test" and meta["spdpose.name"] == "affine"
    x = _inputs(7, 3)[0]  # a batch size neither the trace nor the check used
    expect = x.astype(np.float64) @ net.w.detach().numpy() + net.b.detach().numpy()
    y, y2 = sess.run(["y", "y2"], {"x": x})
    np.testing.assert_allclose(y, expect, atol=1e-5)
    np.testing.assert_allclose(y2, 2 * expect, atol=1e-5)
    assert [p.name for p in tmp_path.iterdir()] == ["affine.onnx"]


def test_a_failed_verification_writes_nothing(tmp_path):
    net = _Affine()
    out = tmp_path / "affine.onnx"

    def off_by_a_little(x):
        y, y2 = net(x)
        return y + 0.01, y2

    with pytest.raises(InputError, match="verification failed.*0.01"):
        _export(net, out, reference=off_by_a_little, tolerance=1e-3)
    assert list(tmp_path.iterdir()) == []
    # The same difference passes a looser bound, and replaces nothing else.
    diffs = _export(net, out, reference=off_by_a_little, tolerance=0.02)
    assert diffs[0] == pytest.approx(0.01, abs=1e-5) and diffs[1] < 1e-5
    assert [p.name for p in tmp_path.iterdir()] == ["affine.onnx"]
