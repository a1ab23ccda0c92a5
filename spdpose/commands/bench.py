"""``spdpose bench``: per-stage timings of the predict path on synthetic frames."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from spdpose.commands import common
from spdpose.commands.common import stderr_console, user_errors
from spdpose.errors import InputError


def _print(console, doc: dict) -> None:
    m = doc["matmul"]
    console.print(f"{doc['frames']} frames ({doc['frame_source']}); {doc['machine']['cpu']}, "
                  f"{doc['machine']['cores']} cores, load {doc['load_average']['before']}; "
                  f"float32 matmul {m['size']}x{m['size']} on {m['threads']} threads: "
                  f"{m['gflops']:.1f} GFLOP/s",
                  markup=False)
    for model in doc["models"]:
        table = Table(title=f"{model['model']}: {model['instances']} instances "
                      f"({model['instances_per_frame']} per frame)", show_lines=False)
        for col in ("stage", "median ms", "p10", "p90", "max"):
            table.add_column(col, justify="right" if col != "stage" else "left")
        for stage, s in model["stages_ms"].items():
            if s["median"] is not None:
                table.add_row(stage, f"{s['median']:.2f}", f"{s['p10']:.2f}", f"{s['p90']:.2f}",
                              f"{s['max']:.2f}")
        console.print(table)
        bound = model["compute_bound_ms_per_instance"]
        ratio = model["network_over_bound"]
        net = model["network_ms_per_instance"]
        fit = model["ransac_ms_per_instance"]
        refine = model.get("refine_ms_per_instance")
        share = model["preprocess_and_fit_share"]
        console.print(
            "per instance: network "
            + (f"{net:.1f} ms" if net is not None else "-")
            + (f" (compute bound {bound:.1f} ms at {model['gflop_per_instance']:.2f} GFLOP, "
               f"x{ratio:.2f})" if bound and ratio else "")
            + (f", RANSAC-Umeyama {fit:.3f} ms" if fit is not None else "")
            + (f", refinement {refine:.3f} ms" if refine else "")
            + (f"; pre-processing, fitting and refinement {100 * share:.1f} % of frame time"
               if share else "")
            + f"; {model['frames_per_second']:.2f} frames/s; peak RSS "
            f"{model['peak_rss_mb']:.0f} MiB", markup=False)
        cmp = model.get("answers_vs_first")
        if cmp and cmp["objects"]:
            console.print(
                f"answers vs {cmp['against']} ({cmp['objects']} objects, "
                f"{cmp['status_changed']} changed status): rotation median "
                f"{cmp['rotation_deg']['median']:.3f} / max {cmp['rotation_deg']['max']:.3f} deg, "
                f"translation {cmp['translation_mm']['median']:.2f} / "
                f"{cmp['translation_mm']['max']:.2f} mm, size {cmp['size_mm']['median']:.2f} / "
                f"{cmp['size_mm']['max']:.2f} mm", markup=False)


def register(app: typer.Typer) -> None:
    """Add the ``bench`` command to the application."""

    @app.command("bench")
    def bench(
        model: list[Path] | None = typer.Option(
            None, "--model", "-m", help="DeformNet ONNX file (repeat to compare; the first is "
            "the reference of the answer differences). Default: the bundled model."),
        segmenter: str | None = typer.Option(
            None, "--segmenter", help="Segmenter ONNX file, 'geometric' for the geometric "
            "detector, or 'none' for the frames' mask files. Default: what predict detects with "
            "(the geometric detector) when the bundled models are installed, else the mask "
            "files."),
        frames: int = typer.Option(20, "--frames", "-n", help="Synthetic frames to time."),
        objects: int = typer.Option(
            4, "--objects", help="Objects placed in each synthetic frame (the paper's timing "
            "is for about 4; 0: 1 to 6 at random)."),
        frames_dir: Path | None = typer.Option(
            None, "--frames-dir", help="Time these NOCS-style frames (with intrinsics.json) "
            "instead of synthetic ones."),
        threads: int = typer.Option(0, "--threads", help="Network threads (0: all cores)."),
        device: str = typer.Option("cpu", "--device", help="cpu or cuda (onnxruntime-gpu)."),
        seed: int = typer.Option(0, "--seed", help="Seed of the scenes and predictions."),
        refine: str | None = common.REFINE_OPTION,
        json_path: Path | None = typer.Option(
            None, "--json", help="Write the figures to this JSON file."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No table on stderr."),
    ) -> None:
        """Time every stage of predict per frame and per instance, against the compute bound."""
        from spdpose.bench import BenchOptions, default_model_paths, run_bench, write_json

        console = stderr_console(quiet)
        with user_errors(console):

            if device not in ("cpu", "cuda"):
                raise InputError("--device", f"must be 'cpu' or 'cuda', got {device!r}")
            default_net, default_seg = default_model_paths()
            models = list(model or ([default_net] if default_net is not None else []))
            if segmenter is None:
                seg = "geometric" if default_seg is not None else None
            elif segmenter.lower() == "none":
                seg = None
            elif segmenter == "geometric":
                seg = segmenter
            else:
                seg = Path(segmenter)
                if not seg.is_file():
                    raise InputError(seg, "segmenter file not found")
            options = BenchOptions(frames=frames, objects=objects or None, seed=seed,
                                   threads=threads, segmenter=seg, frames_dir=frames_dir,
                                   device=device, refine=refine)
            doc = run_bench(models, options,
                            progress=lambda msg: console.print(msg, markup=False))
            if json_path is not None:
                write_json(doc, json_path)
                console.print(f"wrote {json_path}", markup=False)
            _print(console, doc)
