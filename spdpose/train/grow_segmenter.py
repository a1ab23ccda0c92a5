"""A wider RGB-D segmenter computing the same function as a trained one.

The bundled segmenter fits its training frames no better than held-out ones (F1 0.887 on 200 of
its training frames and on the held-out set, ``benchmarks/eval_segmenter.py``): it lacks
capacity rather than data, and training a wider one from scratch would throw away its 54 000
steps. Widening keeps them. Every old output channel reads nothing from
the new input channels (those weights start at zero), so the old channels' activations are
unchanged; the new channels start from the usual random initialisation and feed only new
channels and zero weights. BatchNorm normalises each channel on its own, so this holds in
training mode too, and the heads' logits equal the old ones until the first step. The gradients
of the zero weights are not zero, so the new channels start contributing at once.

Only widening: the network has no residual connections, and an added convolution cannot start
as the identity under a training-mode BatchNorm. Adam's moments are carried over for every old
entry, so the old weights go on as they were training.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch

from spdpose.categories import CATEGORIES
from spdpose.train.checkpoint import load_checkpoint_file, require_kind, write_grown
from spdpose.train.grow import fresh_state
from spdpose.train.segmenter import RgbdSegNet, SegNetConfig, segnet_config


def grown_segnet_config(old: SegNetConfig, *, widths: tuple[int, int, int, int] | None = None,
                        decoder: int | None = None) -> SegNetConfig:
    """``old`` widened; every width must be at least the old one.

    Raises:
        ValueError: a width shrinks, or nothing grows.
    """
    new = replace(old, widths=old.widths if widths is None else tuple(widths),
                  decoder=old.decoder if decoder is None else decoder)
    pairs = [*zip(old.widths, new.widths, strict=True), (old.decoder, new.decoder)]
    if any(b < a for a, b in pairs):
        raise ValueError(f"a widened segmenter cannot shrink: widths {old.widths} -> "
                         f"{new.widths}, decoder {old.decoder} -> {new.decoder}")
    if new == old:
        raise ValueError("nothing to grow: give larger --widths or --decoder")
    return new


def input_segments(cfg: SegNetConfig) -> dict[str, tuple[int, ...]]:
    """Per convolution weight of :class:`RgbdSegNet`: the sizes of the parts its input channels
    are concatenated from, in order (the decoder reads [upsampled deeper features | skip]).
    """
    w1, w2, w3, w4 = cfg.widths
    d = cfg.decoder
    return {"enc1.0.weight": (5,), "enc2.0.weight": (w1,), "enc3.0.0.weight": (w2,),
            "enc3.1.0.weight": (w3,), "enc4.0.0.weight": (w3,), "enc4.1.0.weight": (w4,),
            "enc4.2.0.weight": (w4,), "dec3.0.weight": (w4, w3), "dec2.0.weight": (w3, w2),
            "dec1.0.weight": (w2, w1), "dec1.3.0.weight": (d,), "classes.weight": (d,),
            "boundary.weight": (d,)}


def _embed(old: torch.Tensor, new: torch.Tensor, key: str, old_cfg: SegNetConfig,
           new_cfg: SegNetConfig, *, fill_new: bool) -> torch.Tensor:
    """``new`` (the widened shape) holding ``old`` in its old channels.

    Output channels beyond the old ones keep ``new``'s values when ``fill_new`` (fresh
    weights), else become zero (optimiser moments); in the old output channels, every new
    input channel gets zero.
    """
    out = new.clone() if fill_new else torch.zeros_like(new)
    rows = old.shape[0]
    if old.dim() < 4:  # per-channel vectors: BatchNorm parameters and statistics, biases
        out[:rows] = old
        return out
    out[:rows] = 0.0
    start_old = start_new = 0
    for size_old, size_new in zip(input_segments(old_cfg)[key], input_segments(new_cfg)[key],
                                  strict=True):
        out[:rows, start_new:start_new + size_old] = old[:, start_old:start_old + size_old]
        start_old += size_old
        start_new += size_new
    return out


def grow_segnet_state(state: dict[str, torch.Tensor], old_cfg: SegNetConfig,
                      new_cfg: SegNetConfig, *, seed: int = 0) -> dict[str, torch.Tensor]:
    """The widened network's state dict (:class:`RgbdSegNet` names).

    Args:
        state: the old network's state dict.
        seed: seed of the new channels' initialisation.
    """
    fresh = fresh_state(lambda: RgbdSegNet(len(CATEGORIES), new_cfg), seed)
    return {key: state[key].clone() if state[key].shape == value.shape
            else _embed(state[key], value, key, old_cfg, new_cfg, fill_new=True)
            for key, value in fresh.items()}


def _grow_optimizer(saved_opt: dict, net: RgbdSegNet, old_cfg: SegNetConfig,
                    new_cfg: SegNetConfig) -> dict:
    """Adam state for the widened ``net``: the old moments in the old entries, zero in the
    new ones (the parameters keep their order, so their indices are the old ones).
    """
    grown = torch.optim.Adam(net.parameters()).state_dict()
    grown["param_groups"][0].update(
        {k: v for k, v in saved_opt["param_groups"][0].items() if k != "params"})
    for i, (name, param) in enumerate(net.named_parameters()):
        moments = saved_opt["state"].get(i)
        if not moments:
            continue
        grown["state"][i] = {
            k: (_embed(v, torch.zeros_like(param), name, old_cfg, new_cfg, fill_new=False)
                if k in ("exp_avg", "exp_avg_sq") and v.shape != param.shape else v.clone())
            for k, v in moments.items()}
    return grown


def grow_segmenter_checkpoint(source: Path, output: Path, *,
                              widths: tuple[int, int, int, int] | None = None,
                              decoder: int | None = None, seed: int = 0,
                              saved: dict | None = None) -> tuple[SegNetConfig, SegNetConfig]:
    """Write a segmenter training checkpoint widened from ``source``'s network.

    The new file resumes like any other (``spdpose train segmenter --checkpoint OUTPUT``): the
    same step count, frames seen, training seconds and settings, with the wider configuration
    and ``grown_from`` (the old configuration, the step and the seed).

    Args:
        saved: ``source`` as loaded already (:func:`spdpose.train.checkpoint.load_checkpoint_file`),
            if the caller has it.

    Returns:
        The old and the new configuration.

    Raises:
        ValueError: ``source`` cannot be read or is not a segmenter training checkpoint, or
            nothing widens.
    """
    if saved is None:
        saved = load_checkpoint_file(source)
    require_kind(saved, "segmenter", source)
    old_cfg = segnet_config(saved)
    new_cfg = grown_segnet_config(old_cfg, widths=widths, decoder=decoder)
    net = RgbdSegNet(len(CATEGORIES), new_cfg)
    net.load_state_dict(grow_segnet_state(saved["model"], old_cfg, new_cfg, seed=seed))
    write_grown(saved, output, model=net.state_dict(),
                optimizer=_grow_optimizer(saved["optimizer"], net, old_cfg, new_cfg),
                config=new_cfg.to_dict(), old_config=old_cfg.to_dict(), seed=seed)
    return old_cfg, new_cfg
