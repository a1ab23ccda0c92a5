"""The arithmetic of a training step's forward pass: float32, or bfloat16 autocast.

``bf16`` runs convolutions and matrix products in bfloat16 while the weights, the losses and
the optimiser stay in float32 (PyTorch's mixed precision; bfloat16 has float32's exponent range,
so no loss scaling is needed). On CPUs with AMX or AVX-512 BF16 a step is about 1.5x faster
(BENCHMARKS.md, "Training in bfloat16"). It is a speed option of one call, not part of a run's
saved settings: a run may switch between calls. Elsewhere oneDNN emulates bfloat16 and the
option is slower, not wrong.
"""

from __future__ import annotations

import contextlib

import torch

#: The choices of ``--precision``.
PRECISIONS = ("fp32", "bf16")


def check_precision(precision: str) -> str:
    """``precision`` itself; ValueError when it is not one of :data:`PRECISIONS`."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    return precision


def autocast(precision: str) -> contextlib.AbstractContextManager:
    """A context for the forward pass in ``precision`` (take its outputs back with ``.float()``
    before the losses).
    """
    if check_precision(precision) == "bf16":
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()
