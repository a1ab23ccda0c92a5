"""--init-from: reading a network's weights back from its ONNX export."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from torch import nn  # noqa: E402

from spdpose.errors import InputError  # noqa: E402
from spdpose.models import default_segmenter  # noqa: E402
from spdpose.train.init_from import load_onnx_weights  # noqa: E402
from spdpose.train.onnx_export import export_verified  # noqa: E402


class _Small(nn.Module):
    """Conv + batch norm (folded on export), a transposed linear, two equal biases."""

    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(2, 3, 3, bias=False)
        self.bn = nn.BatchNorm2d(3)
        self.fc = nn.Linear(3, 4)
        self.fc2 = nn.Linear(4, 4)

    def forward(self, x):
        h = torch.relu(self.bn(self.conv(x))).mean(dim=(2, 3))
        return self.fc2(torch.relu(self.fc(h)))


def _trace():
    x = np.random.default_rng(0).normal(0, 1, (2, 2, 8, 8)).astype(np.float32)
    return {"example": (x,), "input_names": ["x"], "output_names": ["y"],
            "dynamic_axes": {"x": {0: "b"}, "y": {0: "b"}}, "opset": 17}


def _trained(seed):
    torch.manual_seed(seed)
    net = _Small()
    with torch.no_grad():  # statistics a training run would have left
        net.bn.running_mean.uniform_(-0.5, 0.5)
        net.bn.running_var.uniform_(0.5, 2.0)
        net.bn.weight.uniform_(0.5, 1.5)
        net.bn.bias.uniform_(-0.2, 0.2)
        net.fc2.bias.zero_()
        net.fc.bias[:] = 0.0  # equal to another tensor: the exporter shares it
    return net.eval()


def test_a_file_gives_back_a_network_computing_the_same(tmp_path):
    trace = _trace()
    source = _trained(1)
    path = tmp_path / "small.onnx"
    export_verified(source, path, trace["example"], trace["example"], metadata={},
                    **{k: trace[k] for k in ("input_names", "output_names", "dynamic_axes",
                                             "opset")})
    fresh = _Small()
    report = load_onnx_weights(fresh, path, trace)
    assert report.parameters == sum(p.numel() for n, p in fresh.named_parameters()
                                    if n != "bn.weight")
    x = torch.from_numpy(np.random.default_rng(5).normal(0, 1, (3, 2, 8, 8)).astype(np.float32))
    with torch.no_grad():
        assert torch.allclose(fresh.eval()(x), source(x), atol=1e-5)
    # the folded norm became the identity plus the file's bias; the linear weight came back as is
    assert torch.equal(fresh.fc2.weight, source.fc2.weight)
    assert torch.allclose(fresh.bn.running_var + fresh.bn.eps, torch.ones(3))


def test_the_file_of_another_network_is_refused():
    net = _Small()
    with pytest.raises(InputError, match="not this network's export"):
        load_onnx_weights(net, default_segmenter(), _trace())
