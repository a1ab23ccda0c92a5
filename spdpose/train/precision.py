"""The arithmetic of a training step's forward pass (float32, or bfloat16 autocast) and the
tensor layout the three image trainers (DeformNet, segmenter, classifier) use in both
(channels-last).

``bf16`` runs convolutions and matrix products in bfloat16 while the weights, the losses and
the optimiser stay in float32 (PyTorch's mixed precision; bfloat16 has float32's exponent range,
so no loss scaling is needed). On CPUs with AMX or AVX-512 BF16 a step is 1.16x (priors
autoencoder, whose float32 Chamfer distance dominates) to 2.7x (classifier) faster than in
float32 (BENCHMARKS.md, "Training in bfloat16"). It is a speed option of one call, not part
of a run's saved settings: a run may switch between calls. Elsewhere oneDNN emulates bfloat16
and the option is slower, not wrong: far slower (a DeformNet step 12.6x as long as in float32 on
a 2-core AVX2 EPYC), so the trainers' first log line warns (:func:`precision_label`).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

#: The choices of ``--precision``.
PRECISIONS = ("fp32", "bf16")


def precision_problem(precision: str) -> str | None:
    """Why ``precision`` is refused ("must be one of fp32, bf16, got ..."), or None."""
    if precision in PRECISIONS:
        return None
    return f"must be one of {', '.join(PRECISIONS)}, got {precision!r}"


def check_precision(precision: str) -> str:
    """``precision`` itself; ValueError when it is not one of :data:`PRECISIONS`."""
    problem = precision_problem(precision)
    if problem is not None:
        raise ValueError(f"precision {problem}")
    return precision


def bf16_native() -> bool | None:
    """Whether this CPU computes bfloat16 in hardware (AMX or AVX-512 BF16); None when this
    PyTorch cannot tell.
    """
    cpu = getattr(torch, "cpu", None)
    probes = [getattr(cpu, name, None) for name in ("_is_amx_tile_supported",
                                                   "_is_avx512_bf16_supported")]
    if not all(callable(probe) for probe in probes):
        return None
    return any(bool(probe()) for probe in probes)


def precision_label(precision: str) -> str:
    """``precision`` for a run's log line, with a warning where bfloat16 is emulated: on a
    2-core AVX2 EPYC a DeformNet step took 12.6x as long in bf16 as in fp32 (BENCHMARKS.md).
    """
    if precision == "bf16" and bf16_native() is False:
        return ("bf16 (warning: this CPU has neither AMX nor AVX-512 BF16, so bfloat16 is "
                "emulated and far slower than fp32 here)")
    return precision


def autocast(precision: str) -> contextlib.AbstractContextManager:
    """A context for the forward pass in ``precision`` (take its outputs back with ``.float()``
    before the losses).
    """
    if check_precision(precision) == "bf16":
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def image_layout(images: torch.Tensor, nhwc: bool = True) -> torch.Tensor:
    """``images`` (B, C, H, W) as channels-last (NHWC), the image trainers' layout;
    ``nhwc=False`` leaves them as they come (the trainers before channels-last, which
    benchmarks compare).
    """
    return images.contiguous(memory_format=torch.channels_last) if nhwc else images


@contextlib.contextmanager
def channels_last(net: torch.nn.Module) -> Iterator[torch.nn.Module]:
    """Hold ``net``'s weights as channels-last (NHWC) tensors inside the block: oneDNN's
    convolutions run faster on them, in both precisions. On leaving, ordinary tensors again, so
    that export and callers see those. The parameters stay the same objects (an optimiser made
    before keeps working).
    """
    net.to(memory_format=torch.channels_last)
    try:
        yield net
    finally:
        net.to(memory_format=torch.contiguous_format)
