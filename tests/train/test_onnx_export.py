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
        _export(net, out, reference=off_by_a_little, atol=1e-3)
    assert list(tmp_path.iterdir()) == []
    # The same difference passes a looser bound, and replaces nothing else.
    diffs = _export(net, out, reference=off_by_a_little, atol=0.02)
    assert diffs[0] == pytest.approx(0.01, abs=1e-5) and diffs[1] < 1e-5
    assert [p.name for p in tmp_path.iterdir()] == ["affine.onnx"]


def _scaled_affine(gain):
    net = _Affine()
    with torch.no_grad():
        net.w.mul_(gain)
        net.b.mul_(gain)
    return net


def test_the_limit_grows_with_the_outputs(tmp_path):
    """A rounding-sized relative difference (2e-6) on outputs in the thousands passes, though it
    is several times the absolute term; the limit is atol + rtol x the largest |output|.
    """
    net = _scaled_affine(1000.0)
    x = _inputs(5, 1)[0].astype(np.float64)
    largest = np.abs(x @ net.w.detach().numpy().astype(np.float64) + net.b.detach().numpy()).max()
    assert 1000 < largest < 10000  # y up to a few thousand, 2y twice that

    def rounded_differently(x):
        y, y2 = net(x)
        return y * (1 + 2e-6), y2

    diffs = _export(net, tmp_path / "big.onnx", reference=rounded_differently, atol=1e-3)
    assert diffs[0] == pytest.approx(2e-6 * largest, rel=0.05) and diffs[0] > 1e-3
    assert (tmp_path / "big.onnx").is_file()
    # the same relative difference at 1e-4 is a wrong answer, not rounding
    def wrong(x):
        y, y2 = net(x)
        return y, y2 * (1 + 1e-4)

    with pytest.raises(InputError, match=r"by [0-9.e-]+ in y2 \(limit 0\.0[0-9]+ = 0\.001 \+ "
                       r"1e-05 x its largest \|value\|"):
        _export(net, tmp_path / "wrong.onnx", reference=wrong, atol=1e-3)
    assert not (tmp_path / "wrong.onnx").exists()


class _BranchOnSign(torch.nn.Module):
    """Negates its outputs for a batch whose sum is negative: a trace keeps only the branch of
    the example it saw, so its ONNX graph is wrong for the other inputs.
    """

    def __init__(self):
        super().__init__()
        self.inner = _scaled_affine(100.0)

    def forward(self, x):
        y, y2 = self.inner(x)
        if x.sum() < 0:
            return -y, -y2
        return y, y2


class _OffInTheGraph(torch.nn.Module):
    """Exact in PyTorch; in the exported graph one output element is off by 0.1 % of the
    output's range (a mis-exported row or a wrong constant).
    """

    def __init__(self):
        super().__init__()
        self.inner = _scaled_affine(100.0)

    def forward(self, x):
        y, y2 = self.inner(x)
        if torch.onnx.is_in_onnx_export():
            bump = torch.zeros_like(y)
            bump[:, 1] = 1e-3 * y.detach().abs().max()
            y = y + bump
        return y, y2


def test_a_broken_graph_fails_verification(tmp_path):
    positive = (np.abs(_inputs(2, 0)[0]),)
    negative = (-np.abs(_inputs(5, 1)[0]),)
    with pytest.raises(InputError, match="verification failed: onnxruntime differs"):
        export_verified(_BranchOnSign(), tmp_path / "branch.onnx", positive, negative,
                        input_names=["x"], output_names=["y", "y2"],
                        dynamic_axes={"x": {0: "B"}, "y": {0: "B"}, "y2": {0: "B"}},
                        metadata={})
    with pytest.raises(InputError, match="verification failed: onnxruntime differs .* in y "):
        _export(_OffInTheGraph(), tmp_path / "off.onnx")
    assert list(tmp_path.iterdir()) == []


def _he_initialised(net, gain=1.0):
    """The official training's initialisation (He, fan-out): large activations."""
    for m in net.modules():
        if isinstance(m, torch.nn.Conv1d | torch.nn.Conv2d | torch.nn.Linear):
            torch.nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
    return net


def test_a_large_activation_deformnet_exports(tmp_path):
    """A He-initialised DeformNet (a small one, for speed) whose last layers give outputs in
    the thousands: float32 rounding alone differs by more than 1e-4 there.
    """
    from spdpose.categories import CATEGORIES
    from spdpose.train.export import export_network, random_inputs
    from spdpose.train.network import DeformNet, DeformNetConfig

    nv = 64
    torch.manual_seed(0)
    net = _he_initialised(DeformNet(DeformNetConfig(nv_prior=nv, widths=(8, 8, 16, 16),
                                                    blocks=(1, 1, 1, 1), stem=8))).eval()
    with torch.no_grad():
        net.assignment[-1].weight.mul_(100.0)
        net.deformation[-1].weight.mul_(100.0)
        _, deltas = net(*(torch.from_numpy(a) for a in random_inputs(3, 1024, 192, nv, 6, 1)))
    assert deltas.abs().max() > 1000
    priors = np.random.default_rng(0).uniform(-0.4, 0.4, (6, nv, 3)).astype(np.float32)
    rep = export_network(net, priors, tmp_path / "big.onnx", categories=list(CATEGORIES))
    assert rep.path.is_file()
    # ... and the file computes what the network computes, to float32 rounding of the values
    sess = onnxruntime.InferenceSession(str(rep.path), providers=["CPUExecutionProvider"])
    inputs = random_inputs(2, 1024, 192, nv, 6, seed=7)
    got = sess.run(None, dict(zip([i.name for i in sess.get_inputs()], inputs, strict=True)))
    net.select_rows = False
    with torch.no_grad():
        want = net(*(torch.from_numpy(a) for a in inputs))
    for a, b in zip(got, want, strict=True):
        np.testing.assert_allclose(a, b.numpy(), rtol=0, atol=1e-5 * float(b.abs().max()))


def _large_logit_export(kind, out):
    """Export a He-initialised segmenter or classifier whose last layers are scaled by 1e4;
    returns the largest |logit| PyTorch gives on a random input of the checked size.
    """
    from spdpose.detect.classifier import ClassifierSpec
    from spdpose.detect.rgbd import RgbdInputSpec
    from spdpose.train.classifier import InstanceClassifierNet, export_classifier
    from spdpose.train.segmenter import RgbdSegNet, export_segmenter

    torch.manual_seed(0)
    if kind == "segmenter":
        net = _he_initialised(RgbdSegNet(6)).eval()
        last, probe = [net.classes, net.boundary], (torch.randn(1, 5, 192, 256),)
    else:
        net = _he_initialised(InstanceClassifierNet(6)).eval()
        last, probe = [net.head[-1]], (torch.randn(3, 5, 96, 96), torch.rand(3, 3) * 2)
    with torch.no_grad():
        for layer in last:
            layer.weight.mul_(1e4)
        largest = max(float(t.abs().max()) for t in torch.atleast_1d(net(*probe)))
    if kind == "segmenter":
        export_segmenter(net, out, RgbdInputSpec(), name="big")
    else:
        export_classifier(net, out, ClassifierSpec(), name="big")
    return largest


@pytest.mark.parametrize("kind", ["segmenter", "classifier"])
def test_large_logit_segmenter_and_classifier_export(tmp_path, kind):
    """The trained segmenter's and classifier's exports use the same scaled criterion."""
    largest = _large_logit_export(kind, tmp_path / "m.onnx")
    assert largest > 1e4 and (tmp_path / "m.onnx").is_file()
