"""What the scripts that run a DeformNet checkpoint on cut held-out instances share: their
arguments (``FOLDER CHECKPOINT --cache DIR --threads N``), the instances, the priors and the
network rebuilt from the checkpoint. Imported by sibling scripts run as ``python benchmarks/X.py``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

PRIORS = Path(__file__).resolve().parents[1] / "models" / "priors" / "priors_synth.npy"


def parser(doc: str) -> argparse.ArgumentParser:
    """An argument parser with the shared positional arguments and options."""
    ap = argparse.ArgumentParser(description=doc.split("\n\n")[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--cache", type=Path, required=True,
                    help="folder for the cut instances (reused when it matches)")
    ap.add_argument("--threads", type=int, default=2)
    return ap


def load(args: argparse.Namespace):
    """(checkpoint dict, instances of ``args.folder``, (6, 1024, 3) float32 priors)."""
    import torch

    from spdpose.train.deformnet_data import build_instances

    torch.set_num_threads(args.threads)
    saved = torch.load(args.checkpoint, weights_only=True)
    data = build_instances([args.folder], args.cache, crop_size=int(saved["crop_size"]),
                           workers=2)
    return saved, data, np.load(PRIORS, allow_pickle=False).astype(np.float32)


def network(saved: dict, *, train: bool):
    """The checkpoint's DeformNet (selected rows), in train or eval mode."""
    from spdpose.train.network import DeformNet, DeformNetConfig

    net = DeformNet(DeformNetConfig.from_dict(saved["config"]), select_rows=True)
    net.load_state_dict(saved["model"])
    return net.train(train)
