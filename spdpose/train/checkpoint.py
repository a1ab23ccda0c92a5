"""A training run's checkpoint and step loop, shared by the DeformNet's, the segmenter's and the
classifier's trainers: resumed when the file exists, saved atomically every few minutes, at the
end and on an interrupt, with the run's training seconds summed over all its sessions. The file
keeps torch's random state too (dropout draws), so a resumed run computes what an uninterrupted
one would have.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from pathlib import Path

import torch

from spdpose.train.export import load_failure


class Checkpoint:
    """Model, optimiser and ``state`` (``step``, ``samples``, ``seconds``, ``precision_steps``)
    of one run.

    ``precision_steps`` counts the steps by their arithmetic (``{"fp32": n, "bf16": m}``); a
    file written before it was kept starts it empty on resume, so its sum can be less than
    ``step`` (the steps before are unrecorded).

    Args:
        path: resumed from when it exists; written as ``<path>.part``, then renamed.
        net, opt: the network and its optimiser (loaded in place on resume).
        extra: saved beside them (settings, input spec); what a resumed file held there is
            ``saved``, for the trainer to read back if it wants.
        check: called with the loaded file before anything is restored; raises when the file
            belongs to another network (e.g. another configuration).
        saved: the file as the caller loaded it already (:func:`read_checkpoint`, to learn its
            network's configuration first), so that it is not read twice.
    """

    def __init__(self, path: Path, net: torch.nn.Module, opt: torch.optim.Optimizer,
                 extra: dict, *, check: Callable[[dict], None] | None = None,
                 saved: dict | None = None):
        self.path, self.net, self.opt, self.extra = path, net, opt, extra
        self.state: dict = {"step": 0, "samples": 0, "seconds": 0.0, "precision_steps": {}}
        #: The resumed file's entries other than model, optimiser and state ({} for a new run).
        self.saved: dict = {}
        if path.is_file():
            if saved is None:
                saved = load_checkpoint_file(path)
            if check is not None:
                check(saved)
            net.load_state_dict(saved["model"])
            opt.load_state_dict(saved["optimizer"])
            self.state = {"precision_steps": {}, **saved["state"]}
            self.state["precision_steps"] = dict(self.state["precision_steps"])
            if "torch_rng" in saved:  # files written before it was kept resume without it
                torch.set_rng_state(saved["torch_rng"])
            self.saved = {k: v for k, v in saved.items()
                          if k not in ("model", "optimizer", "state", "torch_rng")}
        self._mark = time.perf_counter()

    def advance(self, samples: int, precision: str) -> None:
        """Count one step of ``samples`` samples, trained in ``precision`` (``fp32``/``bf16``)."""
        self.state["step"] += 1
        self.state["samples"] += samples
        counts = self.state["precision_steps"]
        counts[precision] = counts.get(precision, 0) + 1

    def save(self) -> None:
        """Write the checkpoint, adding the seconds since the last save to the state."""
        now = time.perf_counter()
        self.state["seconds"] += now - self._mark
        self._mark = now
        tmp = self.path.with_name(self.path.name + ".part")
        torch.save({"model": self.net.state_dict(), "optimizer": self.opt.state_dict(),
                    "state": self.state, "torch_rng": torch.get_rng_state(), **self.extra}, tmp)
        tmp.replace(self.path)


def checkpoint_kind(saved: dict) -> str | None:
    """Which trainer wrote a loaded checkpoint: ``deformnet``, ``segmenter`` or ``classifier``
    (by the entries each one saves beside the model); None for anything else.
    """
    if not {"model", "optimizer", "state"} <= saved.keys():
        return None
    spec = saved.get("spec")
    if isinstance(spec, dict):
        if "input_scale" in spec:
            return "segmenter"
        if "n_pts" in spec:
            return "classifier"
        return None
    return "deformnet" if isinstance(saved.get("config"), dict) else None


def write_grown(saved: dict, output: Path, *, model: dict, optimizer: dict, config: dict,
                old_config: dict, seed: int) -> None:
    """Write a grown network's checkpoint (``spdpose train grow``) atomically: ``saved``'s run
    (step, samples, seconds, settings) with the new ``model``, ``optimizer`` and ``config``,
    and ``grown_from`` (the old configuration, the step and the seed), which the trainers keep
    in every later save.
    """
    grown = {**saved, "model": model, "optimizer": optimizer, "config": config,
             "grown_from": {"config": old_config, "step": int(saved["state"]["step"]),
                            "seed": seed}}
    output.parent.mkdir(parents=True, exist_ok=True)
    tmp = output.with_name(output.name + ".part")
    torch.save(grown, tmp)
    tmp.replace(output)


_KIND_NAMES = {"deformnet": "DeformNet", "segmenter": "segmenter", "classifier": "classifier"}


def load_checkpoint_file(path: Path) -> dict:
    """A training checkpoint file loaded with ``weights_only=True`` (no arbitrary objects).

    Raises:
        ValueError: the file cannot be read as one (not a torch file, truncated, or not a
            dict of entries).
    """
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # (pickle-protocol warnings; the error says more)
            saved = torch.load(path, weights_only=True)
    except Exception as err:  # noqa: BLE001 - whatever torch raises, the file is unusable
        raise ValueError(f"{path}: not a readable training checkpoint "
                         f"({load_failure(err)})") from None
    if not isinstance(saved, dict):
        raise ValueError(f"{path}: not a readable training checkpoint (holds a "
                         f"{type(saved).__name__}, not a dict)")
    return saved


def read_checkpoint(path: Path, kind: str) -> dict | None:
    """The training checkpoint at ``path`` loaded (tensors and plain containers only), or None
    when there is no file.

    Raises:
        ValueError: the file was not written by the ``kind`` trainer (:func:`checkpoint_kind`).
    """
    if not path.is_file():
        return None
    saved = load_checkpoint_file(path)
    require_kind(saved, kind, path)
    return saved


def require_kind(saved: dict, kind: str, path: Path) -> None:
    """Raise ``ValueError("<path>: not a <kind> training checkpoint")`` unless the ``kind``
    trainer wrote ``saved`` (:func:`checkpoint_kind`).
    """
    if checkpoint_kind(saved) != kind:
        raise ValueError(f"{path}: not a {_KIND_NAMES[kind]} training checkpoint")


def settings_changes(saved: dict, given: dict, *, ignore: tuple[str, ...] = ("steps",)) -> str:
    """``"lr 0.001 -> 0.0005, batch 16 -> 8"``: each setting of ``given`` (this call's) that
    differs from ``saved`` (the checkpoint's), as ``name saved -> given``; ``""`` when none does.
    ``steps`` is left out: a larger value is how a run is continued.
    """
    def plain(v):  # a tuple setting may come back from the file as a list
        return list(v) if isinstance(v, tuple | list) else v

    return ", ".join(f"{k} {plain(saved[k])} -> {plain(v)}" for k, v in given.items()
                     if k not in ignore and k in saved and plain(saved[k]) != plain(v))


def log_settings_changes(log: Callable[[str], None] | None, saved: dict, given: dict, *,
                         kept: bool, ignore: tuple[str, ...] = ("steps",)) -> None:
    """Log the settings of this call that differ from a resumed checkpoint's
    (:func:`settings_changes`, leaving out ``ignore``: the settings a resumed run takes from
    this call whatever ``kept`` says), and which ones the run uses: the checkpoint's (``kept``,
    the DeformNet trainer) or this call's (the segmenter and classifier trainers). Nothing when
    none differ or ``log`` is None.
    """
    changes = settings_changes(saved, given, ignore=ignore)
    if not changes or log is None:
        return
    if kept:
        log(f"resuming with the checkpoint's settings, not this command's ({changes})")
    else:
        log(f"resuming with this command's settings, not the checkpoint's ({changes})")


def precision_split(step: int, counts: dict[str, int]) -> str:
    """``"bf16 300, fp32 100, 50 unrecorded"``: a run's steps by arithmetic, in words."""
    parts = [f"{name} {n}" for name, n in sorted(counts.items())]
    unrecorded = step - sum(counts.values())
    if unrecorded > 0:
        parts.append(f"{unrecorded} unrecorded")
    return ", ".join(parts) or "no steps"


def stop_summary(state: dict, seen: str) -> str:
    """``"stopped at step N (bf16 a, fp32 b): S <seen>, T s of training in all"``, the line a
    train command ends with (``state``: a :class:`Checkpoint`'s state).
    """
    return (f"stopped at step {state['step']} "
            f"({precision_split(state['step'], state['precision_steps'])}): "
            f"{state['samples']} {seen}, {state['seconds']:.0f} s of training in all")


def run_steps(ckpt: Checkpoint, steps: int, step: Callable[[], None], *,
              max_seconds: float | None = None, save_every_s: float = 300.0) -> None:
    """Call ``step()`` (which advances ``ckpt.state["step"]``) until ``steps`` or
    ``max_seconds`` of this call, saving every ``save_every_s``, at the end, and on Ctrl-C or
    SIGTERM (re-raised: an interrupted run loses nothing, rerun to continue).
    """
    t0 = last = time.perf_counter()
    try:
        while ckpt.state["step"] < steps:
            if max_seconds is not None and time.perf_counter() - t0 > max_seconds:
                break
            step()
            if time.perf_counter() - last > save_every_s:
                ckpt.save()
                last = time.perf_counter()
    except KeyboardInterrupt:
        ckpt.save()
        raise
    ckpt.save()
