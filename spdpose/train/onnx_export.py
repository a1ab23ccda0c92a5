"""Export of a network to a self-describing ONNX file, verified against PyTorch before it
replaces the output (the DeformNet's, the segmenter's and the instance classifier's exports).
"""

from __future__ import annotations

import io
import os
import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch

from spdpose.errors import InputError
from spdpose.io.outputs import umask_mode

#: A verified export's criterion, per output: max |onnxruntime - PyTorch| <= atol + rtol * the
#: output's largest |PyTorch value|. float32 rounding differs between the two runtimes in
#: proportion to the values (about 1e-6 relative where a He-initialised DeformNet's outputs
#: reach 150), so a fixed bound alone refuses correct exports of large-activation networks;
#: a wrong graph (a lost branch, a wrong row, a wrong resize) is off by far more than 1e-5.
VERIFY_ATOL = 1e-3
VERIFY_RTOL = 1e-5


def verify_limit(reference: np.ndarray, atol: float, rtol: float = VERIFY_RTOL) -> float:
    """The largest |onnxruntime - PyTorch| a verified export allows for one output."""
    return atol + rtol * (float(np.abs(reference).max()) if reference.size else 0.0)


def trace_to_onnx(net: torch.nn.Module, example: tuple[np.ndarray, ...], *,
                  input_names: list[str], output_names: list[str], dynamic_axes: dict,
                  opset: int = 17) -> onnx.ModelProto:
    """The ONNX graph of ``net`` (eval mode) traced on ``example``, unverified and unsaved
    (:func:`export_verified` writes and checks it; :mod:`spdpose.train.init_from` reads the
    weights of a file back through it).
    """
    net = net.eval()
    buffer = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        # The TorchScript exporter warns about its own deprecation and about indexing
        # patterns it handles correctly; the verification of an export is the real check.
        warnings.simplefilter("ignore")
        torch.onnx.export(net, tuple(torch.from_numpy(a) for a in example), buffer,
                          input_names=input_names, output_names=output_names,
                          dynamic_axes=dynamic_axes, opset_version=opset, dynamo=False)
    return onnx.load_from_string(buffer.getvalue())


def export_verified(net: torch.nn.Module, out: Path, example: tuple[np.ndarray, ...],
                    check: tuple[np.ndarray, ...], *, input_names: list[str],
                    output_names: list[str], dynamic_axes: dict, metadata: dict[str, str],
                    opset: int = 17, atol: float = VERIFY_ATOL, rtol: float = VERIFY_RTOL,
                    reference: Callable[..., tuple[torch.Tensor, ...]] | None = None
                    ) -> tuple[float, ...]:
    """Trace ``net`` on ``example``, write ``metadata`` into the file, compare onnxruntime with
    PyTorch on ``check`` (other shapes than the example's, to exercise the dynamic axes) and
    move the file into place; returns the largest difference of each output.

    Args:
        reference: computes the expected outputs from the ``check`` tensors (default: ``net``
            itself); a graph-level saving is verified against the literal network this way.

    Raises:
        InputError: an output differs by more than :func:`verify_limit` allows (nothing is
            written).
    """
    net = net.eval()
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".part",
                                    dir=out.parent if out.parent.exists() else None)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        model = trace_to_onnx(net, example, input_names=input_names, output_names=output_names,
                              dynamic_axes=dynamic_axes, opset=opset)
        del model.metadata_props[:]
        for k, v in metadata.items():
            model.metadata_props.append(onnx.StringStringEntryProto(key=k, value=v))
        onnx.save(model, str(tmp))
        with torch.no_grad():
            ref = (reference or net)(*(torch.from_numpy(a) for a in check))
        ref = [t.numpy() for t in (ref if isinstance(ref, tuple | list) else (ref,))]
        sess = ort.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
        got = sess.run(output_names, dict(zip(input_names, check, strict=True)))
        diffs = []
        for name, a, b in zip(output_names, got, ref, strict=True):
            if a.shape != b.shape:
                raise InputError(out, f"verification failed: onnxruntime's {name} has shape "
                                 f"{a.shape}, PyTorch's {b.shape}")
            diff = float(np.abs(a - b).max()) if b.size else 0.0
            limit = verify_limit(b, atol, rtol)
            if not diff <= limit:  # NaN fails too
                raise InputError(out, f"verification failed: onnxruntime differs from PyTorch "
                                 f"by {diff:.3g} in {name} (limit {limit:.3g} = {atol:g} + "
                                 f"{rtol:g} x its largest |value|, {(limit - atol) / rtol:.3g})")
            diffs.append(diff)
        out.parent.mkdir(parents=True, exist_ok=True)
        os.chmod(tmp, umask_mode())
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return tuple(diffs)
