"""Per category, how far a DeformNet checkpoint's predicted NOCS coordinates collapse toward the
prior's centre, on the instances of held-out NOCS-layout frames (ground-truth masks, the
training cache's cutting rules, 1024 points, no jitter). Needs PyTorch.

    python benchmarks/eval_nocs_spread.py HELDOUT_DIR models/checkpoints/deformnet_lite.pt \
        --cache CACHE_DIR

Columns (means over the category's instances): the four training losses (Chamfer, the
correspondence smooth-L1, assignment entropy in nats, deformation norm), ``spread`` (the
per-axis standard deviation of the predicted NOCS coordinates over that of the true ones,
averaged over the axes: 1 when the prediction spans the object, near 0 when every point is
assigned to the prior's centre) and ``error`` (mean distance between predicted and true NOCS
coordinates, NOCS units). A small spread inflates Umeyama's scale and so the box.

``--by-view`` adds, for the three categories without a symmetry axis, rows split by the side
they are seen from: the direction to the camera in the object's NOCS frame (from Umeyama's fit of
the true NOCS coordinates to the camera points) has a positive component along the axis of the
feature that tells the sides apart (camera: +z, the lens; mug: +x, the handle; laptop: +x, the
open side facing the screen) or not. When a category is good from one side and collapsed from
the other, the two sides' depth and colour look alike to the network.
"""

from __future__ import annotations

import heldout_checkpoint  # sibling module: run as python benchmarks/eval_nocs_spread.py
import numpy as np

#: Axis of the NOCS frame whose sign tells the sides of the category apart (docs/reference.md).
FRONT_AXIS = {"camera": 2, "mug": 0, "laptop": 0}


def main() -> None:  # noqa: D103
    ap = heldout_checkpoint.parser(__doc__)
    ap.add_argument("--by-view", action="store_true",
                    help="split camera, mug and laptop by the side they are seen from")
    args = ap.parse_args()
    import torch

    from spdpose.categories import CATEGORIES
    from spdpose.geometry.align import umeyama
    from spdpose.train.deformnet_train import TrainSettings, make_batch, spd_losses

    saved, data, priors = heldout_checkpoint.load(args)
    net = heldout_checkpoint.network(saved, train=False)
    settings = TrainSettings(train_points=1024, shift_m=0.0, colour_jitter=0.0)
    rng = np.random.default_rng(0)
    rows: dict[int, list[tuple[float, ...]]] = {c: [] for c in range(len(CATEGORIES))}
    sides: dict[str, list[tuple[float, ...]]] = {}
    with torch.no_grad():
        for start in range(0, len(data), 32):
            idx = np.arange(start, min(start + 32, len(data)))
            points, img, choose, cat, prior, nocs, model = make_batch(data, idx, priors, settings,
                                                                      rng)
            assign, deltas = net(points, img, choose, cat, prior)
            coords = torch.bmm(torch.softmax(assign, dim=2), prior + deltas)
            for b in range(len(idx)):
                sl = slice(b, b + 1)
                losses = spd_losses(assign[sl], deltas[sl], prior[sl], nocs[sl], model[sl])
                spread = float(coords[b].std(0).mean() / nocs[b].std(0).mean())
                error = float((coords[b] - nocs[b]).norm(dim=1).mean())
                row = (float(losses["chamfer"]), float(losses["corr"]),
                       float(losses["entropy"]), float(losses["deform"]), spread, error)
                rows[int(cat[b])].append(row)
                name = CATEGORIES[int(cat[b])]
                if args.by_view and name in FRONT_AXIS:
                    fit = umeyama(nocs[b].numpy().astype(np.float64),
                                  points[b].numpy().astype(np.float64))
                    to_camera = fit.rotation.T @ -fit.translation
                    side = "front" if to_camera[FRONT_AXIS[name]] > 0 else "back"
                    sides.setdefault(f"{name} ({side})", []).append(row)
    print("category           n  chamfer   corr  entropy  deform  spread  error")
    named = {CATEGORIES[c]: r for c, r in rows.items()} | dict(sorted(sides.items()))
    for name, r in named.items():
        if not r:
            continue
        m = np.mean(np.array(r), axis=0)
        print(f"{name:<15} {len(r):4d}  {m[0]:.5f}  {m[1]:.3f}  {m[2]:7.2f}  {m[3]:.4f}"
              f"  {m[4]:6.2f}  {m[5]:.3f}")


if __name__ == "__main__":
    main()
