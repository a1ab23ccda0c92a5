"""Chamfer distance between point sets (the paper's Eq. 1), in PyTorch and numpy."""

from __future__ import annotations

import numpy as np
import torch


def chamfer_torch(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Symmetric Chamfer distance, mean over both directions of squared nearest distances.

    Args:
        a: (B, N, 3); b: (B, M, 3).

    Returns:
        (B,) distances (squared units).
    """
    d = torch.cdist(a, b).pow(2)
    return d.min(dim=2).values.mean(dim=1) + d.min(dim=1).values.mean(dim=1)


def chamfer_numpy(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Chamfer distance (squared nearest distances, mean each way) of (N, 3), (M, 3)."""
    a64, b64 = np.asarray(a, np.float64), np.asarray(b, np.float64)
    d = ((a64[:, None, :] - b64[None, :, :]) ** 2).sum(-1)
    return float(d.min(axis=1).mean() + d.min(axis=0).mean())
