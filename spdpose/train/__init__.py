"""Optional PyTorch parts (the ``train`` extra): networks with the official layer names, export
to ONNX, and training. Import :func:`require_torch` first for a clear message without PyTorch.
"""

from __future__ import annotations

from spdpose.errors import SpdposeError

INSTALL_HINT = "this needs PyTorch: pip install 'spdpose[train]' (or scripts/setup.sh train)"


def require_torch():
    """Import and return torch, or raise a SpdposeError with the install hint."""
    try:
        import torch
    except ImportError:  # pragma: no cover - depends on the environment
        raise SpdposeError(INSTALL_HINT) from None
    return torch
