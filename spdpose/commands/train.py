"""``spdpose train``: the project's own models (optional ``train`` extra)."""

from __future__ import annotations

import contextlib
import json
import signal
import time
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path

import typer

from spdpose.categories import CATEGORIES
from spdpose.commands.common import stderr_console, user_errors
from spdpose.detect.classifier import ClassifierSpec
from spdpose.detect.rgbd import RgbdInputSpec, attach_classifier, check_attachable
from spdpose.errors import InputError


@contextlib.contextmanager
def _interruptible(console, checkpoint: Path) -> Iterator[None]:
    """Ctrl-C or SIGTERM: the trainer saves its checkpoint; exit 130 with how to continue."""
    def on_term(signum, frame):  # noqa: ARG001 - the signal API
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    except KeyboardInterrupt:
        console.print(f"interrupted: checkpoint saved in {checkpoint}; rerun the same command "
                      "to continue", markup=False)
        raise typer.Exit(130) from None
    finally:
        signal.signal(signal.SIGTERM, previous)


# Options every training command shares (Typer reads them from the defaults).
_CHECKPOINT = typer.Option(None, "--checkpoint", help="Resume from and save to this file "
                           "(default: the output with .pt).")
_MAX_MINUTES = typer.Option(None, "--max-minutes", help="Stop (checkpoint and export) after "
                            "this long; rerun to continue.")
_THREADS = typer.Option(0, "--threads", help="PyTorch threads (0: its default).")
_PRECISION = typer.Option(
    "fp32", "--precision", help="Forward-pass arithmetic of this call: fp32, or bf16 "
    "(autocast; faster on CPUs with AMX or AVX-512 BF16, by how much depends on the network: "
    "BENCHMARKS.md; elsewhere emulated and many times slower, with a warning).")
_SEED = typer.Option(0, "--seed", help="Seed of initialisation and sampling.")
_LOG = typer.Option(None, "--log", help="Append progress lines here.")
_INIT_FROM = typer.Option(
    None, "--init-from", help="Start a new run from the weights of this ONNX file (a bundled "
    "model or an earlier export of the same network): fine-tuning without a .pt checkpoint.")


def _check_init_from(init_from: Path | None, saved: dict | None, ckpt: Path) -> dict[str, str]:
    """Refuse ``--init-from`` with a missing or unreadable file or a checkpoint that a run
    already wrote, before the training data is cut (after ``require_torch``: this reads the
    train package); returns the file's metadata (empty without ``--init-from``).
    """
    from spdpose.train.init_from import file_metadata, resumed_problem

    if init_from is None:
        return {}
    if not init_from.is_file():
        raise InputError(init_from, "--init-from file not found")
    if saved is not None:
        raise InputError("--init-from", resumed_problem(ckpt, int(saved["state"]["step"])))
    return file_metadata(init_from)


@contextlib.contextmanager
def _about(path: Path) -> Iterator[None]:
    """A ``ValueError("<path>: problem")`` from the training library, as the one-line error
    about ``path``.
    """
    try:
        yield
    except ValueError as err:
        raise InputError(path, str(err).removeprefix(f"{path}: ")) from None


def _read_checkpoint(path: Path, kind: str) -> dict | None:
    """The checkpoint a trainer resumes from (None: a new run), or a one-line error for a file
    that another trainer wrote or that cannot be read.
    """
    from spdpose.train.checkpoint import read_checkpoint

    with _about(path):
        return read_checkpoint(path, kind)


def _check_precision_and_threads(precision: str, threads: int) -> str:
    """Refuse a bad ``--precision`` or ``--threads``; returns the precision for the log line
    (with a warning where bfloat16 is emulated).
    """
    from spdpose.train.precision import precision_label, precision_problem

    problem = precision_problem(precision)
    if problem is not None:
        raise InputError("--precision", problem)
    if threads < 0:
        raise InputError("--threads", f"must be 0 (PyTorch's default) or more, got {threads}")
    return precision_label(precision)


def _stamped_log(console, log: Path | None):
    """``say(line)``: the line with the seconds since now, to stderr and appended to ``log``."""
    t0 = time.perf_counter()

    def say(line: str) -> None:
        stamped = f"{time.perf_counter() - t0:8.1f}s {line}"
        console.print(stamped, markup=False)
        if log is not None:
            with open(log, "a", encoding="utf-8") as fh:
                fh.write(stamped + "\n")

    return say


def _check_scene_folders(folders: list[Path]) -> None:
    """Refuse any path that is not a folder, before a long cut or training starts."""
    for folder in folders:
        if not folder.is_dir():
            raise InputError(folder, "not a folder of synthetic scenes")


def register(app: typer.Typer) -> None:
    """Add the ``train`` command group to the application."""
    train = typer.Typer(help="Train the project's own models (needs the 'train' extra).",
                        no_args_is_help=True)
    app.add_typer(train, name="train")

    @train.command("priors")
    def priors(
        shapes: Path = typer.Argument(..., help="Shape collection from `spdpose synth shapes`."),
        output: Path = typer.Option(..., "--output", "-o", help="Priors .npy to write "
                                    "(the report goes beside it as .json)."),
        epochs: int = typer.Option(150, "--epochs", help="Passes over the collection."),
        batch: int = typer.Option(32, "--batch", help="Shapes per step."),
        lr: float = typer.Option(1e-3, "--lr", help="Adam learning rate."),
        seed: int = _SEED,
        checkpoint: Path | None = typer.Option(
            None, "--checkpoint", help="Resume from and save to this file every epoch."),
        threads: int = _THREADS,
        precision: str = _PRECISION,
        log: Path | None = _LOG,
    ) -> None:
        """Shape priors as in the paper, from an autoencoder over the shape collection.

        Each category's prior is the decoded mean latent code of its instances (1024 points).
        """
        console = stderr_console()
        with user_errors(console):
            from spdpose.train import require_torch

            require_torch()
            from spdpose.train.priors import train_priors

            if epochs < 1 or batch < 1:
                raise InputError("--epochs/--batch", "must be at least 1")
            label = _check_precision_and_threads(precision, threads)
            say = _stamped_log(console, log)
            say(f"training the priors autoencoder on {shapes}; precision {label}")
            report = train_priors(shapes, output, epochs=epochs, batch=batch, lr=lr, seed=seed,
                                  checkpoint=checkpoint, precision=precision, threads=threads,
                                  log=say)
            for cat, value in report.chamfer_prior.items():
                say(f"{cat}: Chamfer prior {value:.5f}, nearest-to-mean instance "
                    f"{report.chamfer_nearest_to_mean[cat]:.5f}, reconstruction "
                    f"{report.chamfer_reconstruction[cat]:.5f}")
            say(f"wrote {output} and {output.with_suffix('.json')}")

    @train.command("deformnet")
    def deformnet(
        data: list[Path] = typer.Argument(..., help="Scene folders from `spdpose synth "
                                          "--model-points 1024`."),
        priors: Path = typer.Option(..., "--priors", help="Shape priors .npy (6, 1024, 3)."),
        output: Path = typer.Option(..., "--output", "-o", help="DeformNet .onnx to write."),
        checkpoint: Path | None = _CHECKPOINT,
        cache: Path | None = typer.Option(
            None, "--cache", help="Folder for the pre-processed instances (default: "
            "<first scene folder>/.deformnet-cache)."),
        steps: int = typer.Option(4000, "--steps", help="Total optimiser steps of the run."),
        batch: int = typer.Option(16, "--batch", help="Instances per step."),
        lr: float = typer.Option(1e-3, "--lr", help="Peak Adam learning rate (cosine decay)."),
        lr_floor: float | None = typer.Option(
            None, "--lr-floor", help="End of the cosine as a fraction of the peak, from this "
            "call on (default: 0.05, or the checkpoint's when resuming; a resumed run may "
            "lower it to anneal its last steps further)."),
        train_points: int = typer.Option(1024, "--train-points",
                                         help="Observed points per instance during training."),
        max_minutes: float | None = _MAX_MINUTES,
        threads: int = _THREADS,
        precision: str = _PRECISION,
        workers: int = typer.Option(2, "--workers", help="Processes cutting the instances."),
        seed: int = _SEED,
        log: Path | None = _LOG,
        init_from: Path | None = _INIT_FROM,
    ) -> None:
        """The light DeformNet, trained with the paper's four losses on synthetic scenes.

        About 1 GFLOP per instance as exported; resumable; the ONNX file holds the priors.

        Verified: each onnxruntime output within 1e-4 + 1e-5 x its largest |value| of PyTorch's.
        """
        console = stderr_console()
        with user_errors(console):
            from spdpose.train import require_torch

            require_torch()
            from spdpose.train.checkpoint import stop_summary
            from spdpose.train.deformnet_data import build_instances
            from spdpose.train.deformnet_train import (
                EXPORT_POINTS,
                LITE_CONFIG,
                LITE_CROP,
                TrainSettings,
                checkpoint_network,
                train_deformnet,
                training_facts,
            )
            from spdpose.train.export import export_network, load_priors
            from spdpose.train.network import DeformNetConfig

            if steps < 1 or batch < 1 or train_points < 32:
                raise InputError("--steps/--batch/--train-points", "must be positive "
                                 "(--train-points at least 32)")
            if lr_floor is not None and not 0.0 <= lr_floor <= 1.0:
                raise InputError("--lr-floor", f"must be between 0 and 1, got {lr_floor}")
            label = _check_precision_and_threads(precision, threads)
            _check_scene_folders(list(data))
            prior_arr = load_priors(priors, LITE_CONFIG.n_cat, LITE_CONFIG.nv_prior)
            ckpt = checkpoint or output.with_suffix(".pt")
            # The network is the checkpoint's (a grown one: `spdpose train grow`), else the
            # light configuration.
            saved = _read_checkpoint(ckpt, "deformnet")
            named = _check_init_from(init_from, saved, ckpt).get("spdpose.network_config")
            cfg, grown_from = checkpoint_network(saved)
            if named is not None:  # a grown network's file names its configuration: train that
                cfg = DeformNetConfig.from_dict(json.loads(named))
            say = _stamped_log(console, log)

            instances = build_instances(list(data), cache or data[0] / ".deformnet-cache",
                                        crop_size=LITE_CROP, seed=seed, workers=workers, log=say)
            say(f"{len(instances)} training instances from {len(data)} folder(s); "
                f"precision {label}")
            settings = TrainSettings(steps=steps, batch=batch, lr=lr, train_points=train_points,
                                     seed=seed)
            with _interruptible(console, ckpt):
                net, state, settings = train_deformnet(
                    instances, prior_arr, ckpt, settings=settings, cfg=cfg, threads=threads,
                    precision=precision,
                    max_seconds=None if max_minutes is None else max_minutes * 60.0, log=say,
                    saved=saved, lr_floor=lr_floor, init_from=init_from)
            say(f"{stop_summary(asdict(state), 'samples')}; checkpoint {ckpt}")
            net.eval()
            report = export_network(
                net, prior_arr, output, categories=list(CATEGORIES), crop_size=LITE_CROP,
                n_pts=EXPORT_POINTS, name=output.stem,
                description=f"light DeformNet trained by spdpose on synthetic scenes with priors "
                f"{priors.name}",
                extra_metadata={"spdpose.network_config": json.dumps(cfg.to_dict()),
                                "spdpose.training": training_facts(state, settings,
                                                                   len(instances),
                                                                   grown_from)})
            diff = max(report.max_abs_diff_assign, report.max_abs_diff_deltas)
            say(f"wrote {output} (verified against PyTorch: {diff:.2g})")

    @train.command("grow")
    def grow(
        source: Path = typer.Argument(..., help="A DeformNet or segmenter training "
                                      "checkpoint (.pt)."),
        output: Path = typer.Option(..., "--output", "-o", help="The grown checkpoint to "
                                    "write; train it with `train deformnet` or `train "
                                    "segmenter --checkpoint`."),
        stem: int | None = typer.Option(None, "--stem", help="DeformNet: channels of the "
                                        "first convolution."),
        widths: str | None = typer.Option(None, "--widths", help="DeformNet: channels of "
                                          "backbone layers 1-4, e.g. 32,64,128,128. "
                                          "Segmenter: of its encoder stages, e.g. "
                                          "48,64,128,192."),
        blocks: str | None = typer.Option(None, "--blocks", help="DeformNet: residual "
                                          "blocks per backbone layer, e.g. 2,2,2,2."),
        decoder: int | None = typer.Option(None, "--decoder", help="Segmenter: channels of "
                                           "its last decoder stage."),
        seed: int = _SEED,
    ) -> None:
        """A wider (or, for DeformNet, deeper) network from a checkpoint, the same function.

        New channels and blocks start so that the outputs are unchanged. For DeformNet the
        colour backbone grows; for the RGB-D segmenter the encoder and decoder widen.

        Training goes on from the same step, with Adam's moments kept for the old weights.
        """
        console = stderr_console()
        with user_errors(console):
            from spdpose.train import require_torch

            require_torch()
            from spdpose.train.checkpoint import checkpoint_kind, load_checkpoint_file
            from spdpose.train.grow import grow_checkpoint
            from spdpose.train.grow_segmenter import grow_segmenter_checkpoint

            def four(name: str, text: str | None) -> tuple[int, int, int, int] | None:
                if text is None:
                    return None
                try:
                    values = tuple(int(v) for v in text.split(","))
                except ValueError:
                    values = ()
                if len(values) != 4 or min(values) < 1:
                    raise InputError(name, f"four positive integers separated by commas, got "
                                     f"{text!r}")
                return values  # type: ignore[return-value]

            def joined(values) -> str:
                return ",".join(map(str, values))

            if not source.is_file():
                raise InputError(source, "checkpoint not found")
            for name, value in (("--stem", stem), ("--decoder", decoder)):
                if value is not None and value < 1:
                    raise InputError(name, f"must be positive, got {value}")
            if output.resolve() == source.resolve():
                raise InputError(output, "must differ from the source checkpoint")
            with _about(source):
                saved = load_checkpoint_file(source)
            kind = checkpoint_kind(saved)
            if kind not in ("deformnet", "segmenter"):
                raise InputError(source, "not a DeformNet or segmenter training checkpoint")
            foreign = (("--decoder", decoder),) if kind == "deformnet" else (
                ("--stem", stem), ("--blocks", blocks))
            for name, value in foreign:
                if value is not None:
                    raise InputError(name, f"does not apply to a {kind} checkpoint")
            width_values, block_values = four("--widths", widths), four("--blocks", blocks)
            with _about(source):
                if kind == "deformnet":
                    old, new = grow_checkpoint(source, output, stem=stem, widths=width_values,
                                               blocks=block_values, seed=seed, saved=saved)
                    change = (f"stem {old.stem} -> {new.stem}, widths {joined(old.widths)} -> "
                              f"{joined(new.widths)}, blocks {joined(old.blocks)} -> "
                              f"{joined(new.blocks)}")
                else:
                    old, new = grow_segmenter_checkpoint(source, output, widths=width_values,
                                                         decoder=decoder, seed=seed, saved=saved)
                    change = (f"segmenter widths {joined(old.widths)} -> {joined(new.widths)}, "
                              f"decoder {old.decoder} -> {new.decoder}")
            console.print(f"wrote {output}: {change}", markup=False)

    @train.command("segmenter")
    def segmenter(
        data: list[Path] = typer.Argument(..., help="Scene folders from `spdpose synth`."),
        output: Path = typer.Option(..., "--output", "-o", help="Segmenter .onnx to write."),
        checkpoint: Path | None = _CHECKPOINT,
        cache: Path | None = typer.Option(
            None, "--cache", help="Folder for the resized frames (default: <first scene "
            "folder>/.segmenter-cache)."),
        steps: int = typer.Option(2000, "--steps", help="Total optimiser steps of the run."),
        batch: int = typer.Option(8, "--batch", help="Frames per step."),
        lr: float = typer.Option(2e-3, "--lr", help="Peak Adam learning rate (cosine decay)."),
        max_minutes: float | None = _MAX_MINUTES,
        threads: int = _THREADS,
        precision: str = _PRECISION,
        workers: int = typer.Option(2, "--workers", help="Processes resizing the frames."),
        seed: int = _SEED,
        class_balance: float = typer.Option(
            0.0, "--class-balance", help="Weigh the category loss by each class's pixel "
            "frequency to this negative power (0: unweighted; 0.5: inverse square root)."),
        log: Path | None = _LOG,
        init_from: Path | None = _INIT_FROM,
    ) -> None:
        """The light RGB-D segmenter, trained on synthetic scenes and exported to ONNX.

        It predicts categories and instance boundaries per pixel at half resolution.

        Verified: each onnxruntime output within 1e-3 + 1e-5 x its largest |value| of PyTorch's.
        """
        console = stderr_console()
        with user_errors(console):
            from spdpose.train import require_torch

            require_torch()
            from spdpose.train.checkpoint import stop_summary
            from spdpose.train.segmenter import (
                SegSettings,
                build_frames,
                checkpoint_segnet,
                export_segmenter,
                train_segmenter,
            )

            if steps < 1 or batch < 1:
                raise InputError("--steps/--batch", "must be at least 1")
            if not 0.0 <= class_balance <= 1.0:
                raise InputError("--class-balance", f"must be in [0, 1], not {class_balance}")
            label = _check_precision_and_threads(precision, threads)
            _check_scene_folders(list(data))
            ckpt = checkpoint or output.with_suffix(".pt")
            # The network is the checkpoint's (a widened one: `spdpose train grow`), else the
            # bundled widths.
            saved = _read_checkpoint(ckpt, "segmenter")
            _check_init_from(init_from, saved, ckpt)
            cfg, grown_from = checkpoint_segnet(saved)
            say = _stamped_log(console, log)

            spec = RgbdInputSpec()
            frames = build_frames(list(data), cache or data[0] / ".segmenter-cache", spec,
                                  workers=workers, log=say)
            if batch > len(frames.rgb):
                raise InputError(data[0], f"only {len(frames.rgb)} frames for batches of {batch}")
            say(f"{len(frames.rgb)} training frames; precision {label}")
            settings = SegSettings(steps=steps, batch=batch, lr=lr, seed=seed,
                                   class_balance=class_balance)
            with _interruptible(console, ckpt):
                net, state = train_segmenter(
                    frames, ckpt, spec, settings=settings, cfg=cfg, threads=threads,
                    precision=precision, log=say,
                    max_seconds=None if max_minutes is None else max_minutes * 60.0, saved=saved,
                    init_from=init_from)
            say(stop_summary(state, "frames seen"))
            training = {**state, "frames": len(frames.rgb), "class_balance": class_balance,
                        "network": cfg.to_dict()}
            if grown_from is not None:
                training["grown_from"] = grown_from
            diff = export_segmenter(net, output, spec, name=output.stem, training=training)
            say(f"wrote {output} (verified against PyTorch: {diff:.2g})")

    @train.command("classifier")
    def classifier(
        data: list[Path] = typer.Argument(..., help="Scene folders from `spdpose synth "
                                          "--model-points 1024`."),
        output: Path = typer.Option(..., "--output", "-o", help="Classifier .onnx to write."),
        checkpoint: Path | None = _CHECKPOINT,
        cache: Path | None = typer.Option(
            None, "--cache", help="Folder for the pre-processed instances: the same cut as "
            "`train deformnet` (default: <first scene folder>/.deformnet-cache)."),
        valid: Path | None = typer.Option(
            None, "--valid", help="Scene folder made with another seed: its accuracy and "
            "confusion are logged at the end (cached in <it>/.deformnet-cache)."),
        steps: int = typer.Option(4000, "--steps", help="Total optimiser steps of the run."),
        batch: int = typer.Option(64, "--batch", help="Instances per step."),
        lr: float = typer.Option(1e-3, "--lr", help="Peak AdamW learning rate (cosine decay)."),
        max_minutes: float | None = _MAX_MINUTES,
        threads: int = _THREADS,
        precision: str = _PRECISION,
        workers: int = typer.Option(2, "--workers", help="Processes cutting the instances."),
        seed: int = _SEED,
        attach_to: Path | None = typer.Option(
            None, "--attach-to", help="An RGB-D segmenter in the output's folder: name the "
            "classifier in its metadata, so that it classifies that segmenter's instances."),
        log: Path | None = _LOG,
        init_from: Path | None = _INIT_FROM,
        proposals: bool = typer.Option(
            False, "--proposals", help="Also train on the geometric detector's proposals of "
            "the scenes: one that is a labelled object (mask IoU >= 0.5) with its category, "
            "one off every labelled object towards no category, so that the detector rejects "
            "scenery (cached in <cache>-proposals)."),
        negative_weight: float = typer.Option(
            0.5, "--negative-weight", help="Weight of a negative proposal's loss (cross-entropy "
            "to equal probabilities) against a labelled instance's."),
    ) -> None:
        """The light instance classifier, trained on synthetic scenes and exported to ONNX.

        Each instance the segmenter finds gets its category from its crop, silhouette, depth, extent.

        Verified: onnxruntime's logits within 1e-3 + 1e-5 x their largest |value| of PyTorch's.
        """
        console = stderr_console()
        with user_errors(console):
            from spdpose.train import require_torch

            require_torch()
            from spdpose.train.checkpoint import stop_summary
            from spdpose.train.classifier import (
                ClassifierSettings,
                accuracy,
                export_classifier,
                train_classifier,
            )
            from spdpose.train.classifier_data import build_proposal_instances, joined
            from spdpose.train.deformnet_data import build_instances

            if steps < 1 or batch < 1:
                raise InputError("--steps/--batch", "must be at least 1")
            if not negative_weight >= 0:
                raise InputError("--negative-weight", "must be at least 0")
            label = _check_precision_and_threads(precision, threads)
            _check_scene_folders([*data, *([valid] if valid is not None else [])])
            if attach_to is not None:

                check_attachable(attach_to, output)  # refused before training
            ckpt = checkpoint or output.with_suffix(".pt")
            saved = _read_checkpoint(ckpt, "classifier")
            _check_init_from(init_from, saved, ckpt)
            say = _stamped_log(console, log)
            spec = ClassifierSpec()
            cache_dir = cache or data[0] / ".deformnet-cache"
            instances = build_instances(list(data), cache_dir, crop_size=spec.crop_size,
                                        seed=seed, workers=workers, log=say)
            if proposals:
                extra = build_proposal_instances(
                    list(data), cache_dir.with_name(cache_dir.name + "-proposals"),
                    crop_size=spec.crop_size, seed=seed, workers=workers, log=say)
                say(f"{len(extra)} proposals of the geometric detector, {extra.negatives} of "
                    "them no labelled object")
                instances = joined(instances, extra)
            say(f"{len(instances)} training instances from {len(data)} folder(s); "
                f"precision {label}")
            settings = ClassifierSettings(steps=steps, batch=batch, lr=lr, seed=seed,
                                          negative_weight=negative_weight)
            with _interruptible(console, ckpt):
                net, state = train_classifier(
                    instances, ckpt, spec, settings=settings, threads=threads,
                    precision=precision, log=say,
                    max_seconds=None if max_minutes is None else max_minutes * 60.0, saved=saved,
                    init_from=init_from)
            say(stop_summary(state, "instances seen"))
            training = {**state, "instances": len(instances)}
            if valid is not None:
                held = build_instances([valid], valid / ".deformnet-cache",
                                       crop_size=spec.crop_size, seed=seed, workers=workers,
                                       log=say)
                acc, confusion, _ = accuracy(net, held, spec)
                training["valid_accuracy"] = round(acc, 4)
                say(f"validation ({valid}, {len(held)} instances): accuracy {acc:.3f}")
                if proposals:
                    held_p = build_proposal_instances(
                        [valid], valid / ".deformnet-cache-proposals", crop_size=spec.crop_size,
                        seed=seed, workers=workers, log=say)
                    acc_p, _, rejected = accuracy(net, held_p, spec)
                    training["valid_proposals_accuracy"] = round(acc_p, 4)
                    say(f"validation proposals ({len(held_p)}, {held_p.negatives} no object): "
                        f"accuracy {acc_p:.3f}" + ("" if rejected is None else
                                                   f", negatives under 0.3: {rejected:.3f}"))
                    if rejected is not None:
                        training["valid_negatives_rejected"] = round(rejected, 4)
                for cat, row in zip(CATEGORIES, confusion, strict=True):
                    say(f"  {cat:>7} -> " + " ".join(f"{int(v):4d}" for v in row))
            diff = export_classifier(net, output, spec, name=output.stem, training=training)
            say(f"wrote {output} (verified against PyTorch: {diff:.2g})")
            if attach_to is not None:

                attach_classifier(attach_to, output)
                say(f"{attach_to} now classifies its instances with {output.name}")
