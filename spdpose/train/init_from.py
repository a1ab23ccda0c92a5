"""Training parameters from a shipped ONNX file (``spdpose train ... --init-from FILE.onnx``),
so that fine-tuning or continuing a bundled model needs no PyTorch checkpoint.

An exported file does not keep the parameters as they were: batch norms are folded into the
convolutions before them, linear weights may be transposed, unnamed initialisers get trace
numbers. Instead of re-implementing those rewrites, the map from parameters to initialisers is
found by tracing the network twice through the same exporter with every parameter element set
to its own index (1, 2, ...), the second time shifted by the number of elements: an initialiser
element that follows the shift is a copy of the parameter element its value names; one that
stays put is a constant of the graph. Batch norms are set to the identity first (scale 1,
running mean 0, running variance 1 - eps), so the folded weights stay copies, and their shifts
end up in the norms' biases. The network then computes what the file computes in eval mode;
the norms' running statistics start afresh when training resumes.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from onnx import numpy_helper
from torch import nn

from spdpose.errors import InputError
from spdpose.train.checkpoint import Checkpoint
from spdpose.train.onnx_export import trace_to_onnx, verify_limit

#: The largest element count the index probe can name exactly in float32.
_MAX_ELEMENTS = 2**23


@dataclass(frozen=True)
class InitReport:
    """What :func:`load_onnx_weights` did.

    Attributes:
        path: the ONNX file.
        parameters: parameter elements set from it.
        max_difference: largest |PyTorch - onnxruntime| of the outputs on the trace inputs.
    """

    path: Path
    parameters: int
    max_difference: float


def _norms(net: nn.Module) -> list[nn.modules.batchnorm._BatchNorm]:
    return [m for m in net.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]


def _identity_norms(net: nn.Module) -> set[int]:
    """Set every batch norm to the identity (plus its bias); returns the ids of their scales,
    which the file cannot give back (they are folded away) and stay 1.
    """
    scales = set()
    for bn in _norms(net):
        with torch.no_grad():
            bn.running_mean.zero_()
            bn.running_var.fill_(1.0 - bn.eps)
            if bn.weight is not None:
                bn.weight.fill_(1.0)
                scales.add(id(bn.weight))
    return scales


def _probed(net: nn.Module, scales: set[int]) -> list[tuple[str, nn.Parameter]]:
    return [(n, p) for n, p in net.named_parameters() if id(p) not in scales]


def _fill_indices(params: list[tuple[str, nn.Parameter]], shift: int) -> None:
    start = 1
    with torch.no_grad():
        for _, p in params:
            n = p.numel()
            p.copy_(torch.arange(start + shift, start + shift + n, dtype=torch.float64)
                    .reshape(p.shape).to(p.dtype))
            start += n


def _initialisers(model: onnx.ModelProto) -> dict[str, np.ndarray]:
    """The initialisers by name, with the names the exporter turned into ``Identity`` nodes of
    an equal initialiser (it shares tensors of equal values, e.g. two zero biases).
    """
    found = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    for node in model.graph.node:
        if node.op_type == "Identity" and node.input[0] in found:
            found[node.output[0]] = found[node.input[0]]
    return found


def _graph_ops(model: onnx.ModelProto) -> list[str]:
    """The operators in graph order, without the ``Identity`` nodes of shared initialisers."""
    names = {i.name for i in model.graph.initializer}
    return [n.op_type for n in model.graph.node
            if not (n.op_type == "Identity" and n.input[0] in names)]


def load_onnx_weights(net: nn.Module, path: str | Path, trace: dict) -> InitReport:
    """Set ``net``'s parameters from the ONNX file ``path`` that the same exporter made.

    Args:
        net: the network, built with the configuration the file was exported from.
        path: the ONNX file.
        trace: the exporter's trace arguments (``example``, ``input_names``,
            ``output_names``, ``dynamic_axes``, ``opset``): the file's own export settings.

    Raises:
        InputError: the file is not this network's export (another graph, other shapes, an
            initialiser that is no copy of a parameter), or the result does not compute what
            the file computes.
    """
    path = Path(path)
    try:
        shipped_model = onnx.load(str(path))
    except Exception as err:  # noqa: BLE001 - any unreadable file is one user error
        raise InputError(path, f"cannot read the ONNX file ({err})") from None
    shipped = _initialisers(shipped_model)
    scales = _identity_norms(net)
    params = _probed(net, scales)
    total = sum(p.numel() for _, p in params)
    if 2 * total >= _MAX_ELEMENTS:
        raise InputError(path, f"{total} parameter elements: too many for the index probe")
    kwargs = {k: trace[k] for k in ("input_names", "output_names", "dynamic_axes", "opset")}
    _fill_indices(params, 0)
    first = trace_to_onnx(net, trace["example"], **kwargs)
    _fill_indices(params, total)
    second = _initialisers(trace_to_onnx(net, trace["example"], **kwargs))
    if _graph_ops(first) != _graph_ops(shipped_model):
        raise InputError(path, "its graph is not this network's export (another architecture "
                         "or another spdpose version's exporter)")
    flat = np.zeros(total, np.float64)
    seen = np.zeros(total, bool)
    for name, a in _initialisers(first).items():
        b = second[name]
        if name not in shipped or shipped[name].shape != a.shape:
            raise InputError(path, f"initialiser {name!r} is missing or of another shape")
        a64, b64 = a.astype(np.float64).ravel(), b.astype(np.float64).ravel()
        moved = np.abs(b64 - a64 - total) < 0.5
        if not moved.any():
            if not np.array_equal(a, shipped[name]):
                raise InputError(path, f"constant {name!r} differs from this network's")
            continue
        if not moved.all():
            raise InputError(path, f"initialiser {name!r} mixes parameters and constants")
        index = np.rint(a64).astype(np.int64) - 1
        if np.abs(a64 - (index + 1)).max() > 0.25 or index.min() < 0 or index.max() >= total:
            raise InputError(path, f"initialiser {name!r} is not a copy of parameters")
        flat[index] = shipped[name].astype(np.float64).ravel()
        seen[index] = True
    if not seen.all():
        start, missing = 0, []
        for pname, p in params:
            if not seen[start:start + p.numel()].all():
                missing.append(pname)
            start += p.numel()
        raise InputError(path, f"holds no values for {', '.join(missing[:4])}")
    start = 0
    with torch.no_grad():
        for _, p in params:
            n = p.numel()
            p.copy_(torch.from_numpy(flat[start:start + n]).reshape(p.shape).to(p.dtype))
            start += n
    return InitReport(path, total, _check_outputs(net, shipped_model, path, trace))


def _check_outputs(net: nn.Module, model: onnx.ModelProto, path: Path, trace: dict) -> float:
    """The largest difference of ``net`` (eval) from onnxruntime running ``model`` (the file
    ``path``, already loaded).
    """
    net.eval()
    with torch.no_grad():
        ref = net(*(torch.from_numpy(a) for a in trace["example"]))
    ref = [t.numpy() for t in (ref if isinstance(ref, tuple | list) else (ref,))]
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    got = sess.run(trace["output_names"],
                   dict(zip(trace["input_names"], trace["example"], strict=True)))
    worst = 0.0
    for name, a, b in zip(trace["output_names"], got, ref, strict=True):
        diff = float(np.abs(a - b).max()) if b.size else 0.0
        if not diff <= verify_limit(b, 1e-3):
            raise InputError(path, f"the network set from it differs from the file by "
                             f"{diff:.3g} in {name}")
        worst = max(worst, diff)
    return worst


def resumed_problem(checkpoint: Path, steps: int) -> str:
    """The message for ``--init-from`` with a checkpoint that a run has already written."""
    return (f"starts a new run, but {checkpoint} is {steps} steps on: continue it without "
            "--init-from, or give another --checkpoint")


def file_metadata(path: str | Path) -> dict[str, str]:
    """The ``metadata_props`` of an ONNX file, read without its weights' external data."""
    try:
        model = onnx.load(str(path), load_external_data=False)
    except Exception as err:  # noqa: BLE001 - any unreadable file is one user error
        raise InputError(path, f"cannot read the ONNX file ({err})") from None
    return {p.key: p.value for p in model.metadata_props}


def start_from_onnx(ckpt: Checkpoint, path: Path | None, trace: dict, log=None) -> None:
    """Begin a new training run from the weights of the ONNX file ``path`` (``--init-from``),
    and keep which file it was in the checkpoint (also in every later save of a resumed run).

    Raises:
        InputError: the checkpoint has steps already (a resumed run continues its own
            weights), or from :func:`load_onnx_weights`.
    """
    if "init_from" in ckpt.saved:
        ckpt.extra["init_from"] = ckpt.saved["init_from"]
    if path is None:
        return
    if ckpt.state["step"] > 0:
        raise InputError("--init-from", resumed_problem(ckpt.path, ckpt.state["step"]))
    report = load_onnx_weights(ckpt.net, path, trace)
    ckpt.net.train()
    digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    ckpt.extra["init_from"] = {"file": Path(path).name, "sha256": digest}
    if log is not None:
        log(f"weights from {path} ({report.parameters} parameters; the network computes what "
            f"the file does within {report.max_difference:.2g})")
