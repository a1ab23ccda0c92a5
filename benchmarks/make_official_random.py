"""The official-size DeformNet with random weights, for timing (the official weights cannot be
downloaded where spdpose is developed). Needs PyTorch (``scripts/setup.sh train``).

Usage:

    .venv/bin/python benchmarks/make_official_random.py OUT_DIR [--seed 0]

Writes ``OUT_DIR/full.onnx`` (the default export: only the selected category's rows of the last
assignment and deformation layers) and ``OUT_DIR/full_allrows.onnx`` (the reference's graph: all
six categories' rows, then the selection), both from the same weights (``torch.manual_seed``)
with the project's synthetic shape priors, through ``spdpose.train.export.export_network`` (the
path of ``spdpose export deformnet``, verified against PyTorch). The answers of a random network
are meaningless; its speed is the official network's.
"""

from __future__ import annotations

import argparse
from pathlib import Path

PRIORS = Path(__file__).resolve().parents[1] / "models" / "priors" / "priors_synth.npy"


def main() -> None:  # noqa: D103
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=0, help="PyTorch threads (0: default)")
    args = parser.parse_args()
    import torch

    from spdpose.categories import CATEGORIES
    from spdpose.train.export import export_network, load_priors
    from spdpose.train.network import DeformNet

    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    priors = load_priors(PRIORS, len(CATEGORIES), 1024)
    net = DeformNet(select_rows=True)
    args.out.mkdir(parents=True, exist_ok=True)
    for select, name in ((True, "full.onnx"), (False, "full_allrows.onnx")):
        net.select_rows = select
        rep = export_network(net, priors, args.out / name, categories=list(CATEGORIES),
                             name=Path(name).stem, description="official-size DeformNet with "
                             f"random weights (seed {args.seed}), for timing only")
        print(f"wrote {rep.path} ({rep.n_params / 1e6:.2f} M parameters, verified: "
              f"{max(rep.max_abs_diff_assign, rep.max_abs_diff_deltas):.2g})")


if __name__ == "__main__":
    main()
