"""A wider and deeper colour backbone for a trained DeformNet, computing the same function.

Training a larger network from scratch costs about 20 h on two cores; growing the trained one
keeps what it learnt and lets the new capacity train from there. The grown network's old
channels read nothing from the new ones (those weights start at zero), new channels start from
the usual random initialisation, and each added residual block starts with its second
convolution at zero, so it passes its (non-negative, post-ReLU) input through unchanged. The
outputs are therefore the old network's, up to rounding, until the first step; the gradients of
the zero weights are not zero, so the new channels and blocks start learning at once.

Only the backbone grows (``stem``, ``widths``, ``blocks``): in the light network it is 0.06 of
0.96 GFLOP per instance, while the colour cues that the hard categories need (a mug's handle, a
camera's lens) have to come from it. Adam's moments are carried over for every old entry, so
the old weights go on as they were training.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch

from spdpose.train.checkpoint import load_checkpoint_file, require_kind, write_grown
from spdpose.train.network import BACKBONE_PLAN, DeformNet, DeformNetConfig, has_projection

_UP_1 = "psp.up_1.conv.0.weight"


def grown_config(old: DeformNetConfig, *, stem: int | None = None,
                 widths: tuple[int, int, int, int] | None = None,
                 blocks: tuple[int, int, int, int] | None = None) -> DeformNetConfig:
    """``old`` with a new backbone; every size must be at least the old one.

    Raises:
        ValueError: a size shrinks, or nothing grows.
    """
    new = replace(old, stem=old.stem if stem is None else stem,
                  widths=old.widths if widths is None else tuple(widths),
                  blocks=old.blocks if blocks is None else tuple(blocks))
    pairs = [(old.stem, new.stem), *zip(old.widths, new.widths, strict=True),
             *zip(old.blocks, new.blocks, strict=True)]
    if any(b < a for a, b in pairs):
        raise ValueError(f"a grown backbone cannot shrink: stem {old.stem} -> {new.stem}, "
                         f"widths {old.widths} -> {new.widths}, blocks {old.blocks} -> "
                         f"{new.blocks}")
    if new == old:
        raise ValueError("nothing to grow: give a larger --stem, --widths or --blocks")
    if _projected(old) != _projected(new):
        raise ValueError("the growth would give a layer a projection shortcut it did not have "
                         f"(widths {old.widths} -> {new.widths}, stem {old.stem} -> {new.stem}): "
                         "grow the stem and the widths of layers 1-4 so that the layers that "
                         "kept their width keep it")
    return new


def _projected(cfg: DeformNetConfig) -> list[bool]:
    """Per backbone layer: whether its first block has a 1x1 projection shortcut."""
    inputs = (cfg.stem, *cfg.widths[:3])
    return [has_projection(c_in, c_out, stride)
            for (stride, _), c_in, c_out in zip(BACKBONE_PLAN, inputs, cfg.widths, strict=True)]


def _embed(old: torch.Tensor, new: torch.Tensor, key: str, old_cfg: DeformNetConfig,
           new_cfg: DeformNetConfig, *, fill_new: bool) -> torch.Tensor:
    """``new`` (the grown shape) holding ``old`` in its old channels.

    Output rows beyond the old ones keep ``new``'s values when ``fill_new`` (fresh weights),
    else become zero (optimiser moments); inputs beyond the old ones are zero in the old rows.
    """
    out = new.clone() if fill_new else torch.zeros_like(new)
    if key == _UP_1:  # input: [backbone (widths[3]) | pyramid stages], the backbone grown
        rows = old.shape[0]
        out[:rows] = 0.0
        width_old, width_new = old_cfg.widths[3], new_cfg.widths[3]
        out[:rows, :width_old] = old[:, :width_old]
        out[:rows, width_new:] = old[:, width_old:]
        return out
    index = tuple(slice(0, n) for n in old.shape)
    if old.dim() >= 2:
        out[: old.shape[0]] = 0.0  # old rows: nothing from the new inputs
    out[index] = old
    return out


def fresh_state(build, seed: int) -> dict[str, torch.Tensor]:
    """The state dict of ``build()``, a network initialised under ``seed``; the caller's random
    state stays as it was.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build().state_dict()


def grow_state(state: dict[str, torch.Tensor], old_cfg: DeformNetConfig,
               new_cfg: DeformNetConfig, *, seed: int = 0) -> dict[str, torch.Tensor]:
    """The grown network's state dict (:class:`DeformNet` parameter names).

    Args:
        state: the old network's state dict.
        seed: seed of the new channels' and blocks' initialisation.
    """
    fresh = fresh_state(lambda: DeformNet(new_cfg, select_rows=True), seed)
    out = {}
    for key, value in fresh.items():
        if key not in state:  # a new residual block: identity while its conv2 is zero
            out[key] = torch.zeros_like(value) if key.endswith("conv2.weight") else value
        elif state[key].shape == value.shape:
            out[key] = state[key].clone()
        else:
            out[key] = _embed(state[key], value, key, old_cfg, new_cfg, fill_new=True)
    return out


def _grow_optimizer(saved_opt: dict, old_names: list[str], new_net: DeformNet,
                    old_cfg: DeformNetConfig, new_cfg: DeformNetConfig) -> dict:
    """Adam state for ``new_net``: the old moments in the old entries, zero in the new ones,
    no state for the parameters of new blocks (Adam starts those afresh).
    """
    opt = torch.optim.Adam(new_net.parameters(), lr=saved_opt["param_groups"][0]["lr"])
    grown = opt.state_dict()
    group = {k: v for k, v in saved_opt["param_groups"][0].items() if k != "params"}
    grown["param_groups"][0].update(group)
    old_state = saved_opt["state"]
    index_of = {name: i for i, name in enumerate(old_names)}
    for i, (name, param) in enumerate(new_net.named_parameters()):
        moments = old_state.get(index_of.get(name, -1))
        if not moments:
            continue
        entry = {}
        for k, v in moments.items():
            if k in ("exp_avg", "exp_avg_sq") and v.shape != param.shape:
                v = _embed(v, torch.zeros_like(param), name, old_cfg, new_cfg, fill_new=False)
            entry[k] = v.clone()
        grown["state"][i] = entry
    return grown


def grow_checkpoint(source: Path, output: Path, *, stem: int | None = None,
                    widths: tuple[int, int, int, int] | None = None,
                    blocks: tuple[int, int, int, int] | None = None, seed: int = 0,
                    saved: dict | None = None) -> tuple[DeformNetConfig, DeformNetConfig]:
    """Write a DeformNet training checkpoint whose backbone is grown from ``source``'s.

    The new file resumes like any other (``spdpose train deformnet --checkpoint OUTPUT``): the
    same step count, samples, training seconds and settings, with the grown configuration.

    Args:
        saved: ``source`` as loaded already (:func:`spdpose.train.checkpoint.load_checkpoint_file`),
            if the caller has it.

    Returns:
        The old and the new configuration.

    Raises:
        ValueError: ``source`` cannot be read or is not a DeformNet training checkpoint, or the
            sizes do not grow.
    """
    if saved is None:
        saved = load_checkpoint_file(source)
    require_kind(saved, "deformnet", source)
    old_cfg = DeformNetConfig.from_dict(saved["config"])
    new_cfg = grown_config(old_cfg, stem=stem, widths=widths, blocks=blocks)
    old_net = DeformNet(old_cfg, select_rows=True)
    old_names = [name for name, _ in old_net.named_parameters()]
    new_net = DeformNet(new_cfg, select_rows=True)
    new_net.load_state_dict(grow_state(saved["model"], old_cfg, new_cfg, seed=seed))
    write_grown(saved, output, model=new_net.state_dict(),
                optimizer=_grow_optimizer(saved["optimizer"], old_names, new_net, old_cfg,
                                          new_cfg),
                config=new_cfg.to_dict(), old_config=old_cfg.to_dict(), seed=seed)
    return old_cfg, new_cfg
