"""``spdpose train``: the project's own models (optional ``train`` extra)."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from spdpose.commands.common import stderr_console, user_errors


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
