"""``spdpose train``: the project's own models (optional ``train`` extra)."""

from __future__ import annotations

import contextlib
import json
import signal
import time
from collections.abc import Iterator
from pathlib import Path

import typer

from spdpose.commands.common import stderr_console, user_errors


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
        seed: int = typer.Option(0, "--seed", help="Seed of initialisation and sampling."),
        checkpoint: Path | None = typer.Option(
            None, "--checkpoint", help="Resume from and save to this file every epoch."),
        log: Path | None = typer.Option(None, "--log", help="Append progress lines here."),
    ) -> None:
        """Shape priors as in the paper: an autoencoder over the collection; each category's
        prior is the decoded mean latent code of its instances (1024 points).
        """
        console = stderr_console()
        with user_errors(console):
            from spdpose.errors import InputError
            from spdpose.train import require_torch

            require_torch()
            from spdpose.train.priors import train_priors

            if epochs < 1 or batch < 1:
                raise InputError("--epochs/--batch", "must be at least 1")
            t0 = time.perf_counter()

            def say(line: str) -> None:
                stamped = f"{time.perf_counter() - t0:8.1f}s {line}"
                console.print(stamped, markup=False)
                if log is not None:
                    with open(log, "a", encoding="utf-8") as fh:
                        fh.write(stamped + "\n")

            report = train_priors(shapes, output, epochs=epochs, batch=batch, lr=lr, seed=seed,
                                  checkpoint=checkpoint, log=say)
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
        checkpoint: Path | None = typer.Option(
            None, "--checkpoint", help="Resume from and save to this file (default: the "
            "output with .pt)."),
        cache: Path | None = typer.Option(
            None, "--cache", help="Folder for the pre-processed instances (default: "
            "<first scene folder>/.deformnet-cache)."),
        steps: int = typer.Option(4000, "--steps", help="Total optimiser steps of the run."),
        batch: int = typer.Option(16, "--batch", help="Instances per step."),
        lr: float = typer.Option(1e-3, "--lr", help="Peak Adam learning rate (cosine decay)."),
        train_points: int = typer.Option(1024, "--train-points",
                                         help="Observed points per instance during training."),
        max_minutes: float | None = typer.Option(
            None, "--max-minutes", help="Stop (checkpoint and export) after this long; rerun "
            "to continue."),
        threads: int = typer.Option(0, "--threads", help="PyTorch threads (0: its default)."),
        workers: int = typer.Option(2, "--workers", help="Processes cutting the instances."),
        seed: int = typer.Option(0, "--seed", help="Seed of initialisation and sampling."),
        log: Path | None = typer.Option(None, "--log", help="Append progress lines here."),
    ) -> None:
        """The light DeformNet (about 1.5 GFLOP per instance), trained with the paper's four
        losses on synthetic scenes; resumable; exported to ONNX with the priors inside.
        """
        console = stderr_console()
        with user_errors(console):
            from spdpose.errors import InputError
            from spdpose.train import require_torch

            require_torch()
            from spdpose.categories import CATEGORIES
            from spdpose.train.deformnet_data import build_instances
            from spdpose.train.deformnet_train import (
                LITE_CONFIG,
                LITE_CROP,
                TrainSettings,
                train_deformnet,
                training_facts,
            )
            from spdpose.train.export import export_network, load_priors

            if steps < 1 or batch < 1 or train_points < 32:
                raise InputError("--steps/--batch/--train-points", "must be positive "
                                 "(--train-points at least 32)")
            for folder in data:
                if not folder.is_dir():
                    raise InputError(folder, "not a folder of synthetic scenes")
            prior_arr = load_priors(priors, LITE_CONFIG.n_cat, LITE_CONFIG.nv_prior)
            ckpt = checkpoint or output.with_suffix(".pt")
            t0 = time.perf_counter()

            def say(line: str) -> None:
                stamped = f"{time.perf_counter() - t0:8.1f}s {line}"
                console.print(stamped, markup=False)
                if log is not None:
                    with open(log, "a", encoding="utf-8") as fh:
                        fh.write(stamped + "\n")

            instances = build_instances(list(data), cache or data[0] / ".deformnet-cache",
                                        crop_size=LITE_CROP, seed=seed, workers=workers, log=say)
            say(f"{len(instances)} training instances from {len(data)} folder(s)")
            settings = TrainSettings(steps=steps, batch=batch, lr=lr, train_points=train_points,
                                     seed=seed)
            with _interruptible(console, ckpt):
                net, state = train_deformnet(
                    instances, prior_arr, ckpt, settings=settings, threads=threads,
                    max_seconds=None if max_minutes is None else max_minutes * 60.0, log=say)
            say(f"stopped at step {state.step}: {state.samples} samples, "
                f"{state.seconds:.0f} s of training in all; checkpoint {ckpt}")
            net.eval()
            report = export_network(
                net, prior_arr, output, categories=list(CATEGORIES), crop_size=LITE_CROP,
                n_pts=1024, name=output.stem,
                description=f"light DeformNet trained by spdpose on synthetic scenes with priors "
                f"{priors.name}",
                extra_metadata={"spdpose.network_config": json.dumps(LITE_CONFIG.to_dict()),
                                "spdpose.training": training_facts(state, settings,
                                                                   len(instances))})
            diff = max(report.max_abs_diff_assign, report.max_abs_diff_deltas)
            say(f"wrote {output} (verified against PyTorch: {diff:.2g})")

    @train.command("segmenter")
    def segmenter(
        data: list[Path] = typer.Argument(..., help="Scene folders from `spdpose synth`."),
        output: Path = typer.Option(..., "--output", "-o", help="Segmenter .onnx to write."),
        checkpoint: Path | None = typer.Option(
            None, "--checkpoint", help="Resume from and save to this file (default: the "
            "output with .pt)."),
        cache: Path | None = typer.Option(
            None, "--cache", help="Folder for the resized frames (default: <first scene "
            "folder>/.segmenter-cache)."),
        steps: int = typer.Option(2000, "--steps", help="Total optimiser steps of the run."),
        batch: int = typer.Option(8, "--batch", help="Frames per step."),
        lr: float = typer.Option(2e-3, "--lr", help="Peak Adam learning rate (cosine decay)."),
        max_minutes: float | None = typer.Option(
            None, "--max-minutes", help="Stop (checkpoint and export) after this long; rerun "
            "to continue."),
        threads: int = typer.Option(0, "--threads", help="PyTorch threads (0: its default)."),
        workers: int = typer.Option(2, "--workers", help="Processes resizing the frames."),
        seed: int = typer.Option(0, "--seed", help="Seed of initialisation and sampling."),
        class_balance: float = typer.Option(
            0.0, "--class-balance", help="Weigh the category loss by each class's pixel "
            "frequency to this negative power (0: unweighted; 0.5: inverse square root)."),
        log: Path | None = typer.Option(None, "--log", help="Append progress lines here."),
    ) -> None:
        """The light RGB-D segmenter (categories + instance boundaries per pixel at half
        resolution), trained on synthetic scenes and exported to ONNX.
        """
        console = stderr_console()
        with user_errors(console):
            from spdpose.errors import InputError
            from spdpose.train import require_torch

            require_torch()
            from spdpose.rgbd_segmenter import RgbdInputSpec
            from spdpose.train.segmenter import (
                SegSettings,
                build_frames,
                export_segmenter,
                train_segmenter,
            )

            if steps < 1 or batch < 1:
                raise InputError("--steps/--batch", "must be at least 1")
            if not 0.0 <= class_balance <= 1.0:
                raise InputError("--class-balance", f"must be in [0, 1], not {class_balance}")
            for folder in data:
                if not folder.is_dir():
                    raise InputError(folder, "not a folder of synthetic scenes")
            t0 = time.perf_counter()

            def say(line: str) -> None:
                stamped = f"{time.perf_counter() - t0:8.1f}s {line}"
                console.print(stamped, markup=False)
                if log is not None:
                    with open(log, "a", encoding="utf-8") as fh:
                        fh.write(stamped + "\n")

            spec = RgbdInputSpec()
            frames = build_frames(list(data), cache or data[0] / ".segmenter-cache", spec,
                                  workers=workers, log=say)
            if batch > len(frames.rgb):
                raise InputError(data[0], f"only {len(frames.rgb)} frames for batches of {batch}")
            say(f"{len(frames.rgb)} training frames")
            settings = SegSettings(steps=steps, batch=batch, lr=lr, seed=seed,
                                   class_balance=class_balance)
            ckpt = checkpoint or output.with_suffix(".pt")
            with _interruptible(console, ckpt):
                net, state = train_segmenter(
                    frames, ckpt, spec, settings=settings, threads=threads, log=say,
                    max_seconds=None if max_minutes is None else max_minutes * 60.0)
            say(f"stopped at step {state['step']}: {state['samples']} frames seen, "
                f"{state['seconds']:.0f} s of training in all")
            diff = export_segmenter(net, output, spec, name=output.stem,
                                    training={**state, "frames": len(frames.rgb),
                                              "class_balance": class_balance})
            say(f"wrote {output} (verified against PyTorch: {diff:.2g})")
