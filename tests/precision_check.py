"""What every trainer's bfloat16 test checks: at the same weights and on the same batch, the
losses in bfloat16 are within 1 % of float32's and the gradient keeps its direction (cosine
above 0.98) while really coming from another arithmetic (not equal).
"""

from collections.abc import Callable


def assert_bf16_follows_fp32(net, losses_of: Callable) -> None:
    """``losses_of(precision)`` -> a tuple of scalar loss tensors of ``net``; their sum is what
    the trainer minimises. A ``net`` with dropout or batch normalisation should be in eval mode
    (no dropout draws, fixed statistics), so that only the arithmetic differs between the two
    passes.
    """
    import torch

    found = {}
    for precision in ("fp32", "bf16"):
        net.zero_grad()
        losses = losses_of(precision)
        sum(losses).backward()
        found[precision] = ([float(v.detach()) for v in losses],
                            torch.cat([p.grad.flatten() for p in net.parameters()]))
    (l32, g32), (l16, g16) = found["fp32"], found["bf16"]
    for a, b in zip(l32, l16, strict=True):
        assert abs(b - a) <= 0.01 * abs(a), (a, b)
    cosine = float(g16.double() @ g32.double() / (g16.double().norm() * g32.double().norm()))
    assert cosine > 0.98, cosine
    assert not torch.equal(g16, g32)
