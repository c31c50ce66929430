"""Command-line entry points of this stage (registered on the top-level ``aquajepa`` app):
``aquajepa benchmark``, ``aquajepa benchmark-plot``, ``aquajepa benchmark-video``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from aquajepa.cli_errors import cap_workers, check_output_dir, check_output_file
from aquajepa.facts import TRAINING_SEEDS

TRAINING_SEEDS_TEXT = ",".join(map(str, TRAINING_SEEDS))

def register(app: typer.Typer) -> None:
    """Add this stage's sub-commands to ``app``."""

    @app.command("benchmark")
    def benchmark(
        study: Annotated[str, typer.Option(
            "--study", help="ensemble (720 runs), seedwise (2,160 runs) or calibration (the diagnostic "
                            "controllers blind, reactive, oracle: 360 runs, no checkpoints)")],
        out: Annotated[Path, typer.Option("--out", help="results directory (resumable)")],
        models: Annotated[Path | None, typer.Option(
            "--models", help="directory with <method>/seed<S>/ checkpoints (not for --study calibration)")] = None,
        replicates: Annotated[int, typer.Option("--replicates", min=1, help="replicates of the 24 cells")] = 5,
        image_size: Annotated[str | None, typer.Option(
            "--image-size", help="HxW rendered by the simulator (default: the models' size)")] = None,
        batch_size: Annotated[int | None, typer.Option(
            "--batch-size", min=1, help="max environments per lockstep batch (default: all)")] = None,
        threads: Annotated[int | None, typer.Option(
            "--threads", min=1, help="torch threads (per worker; default 1 with --workers > 1)")] = None,
        workers: Annotated[int, typer.Option(
            "--workers", min=1, help="processes running controller batches in parallel")] = 1,
        seeds: Annotated[str, typer.Option("--seeds", help="training seeds, comma-separated")] = TRAINING_SEEDS_TEXT,
        execution: Annotated[str, typer.Option(
            "--execution", help="sequence: the chosen candidate's 5 commands run between replans; first: its "
                                "first command held (the paper's text); docs/planner.md")] = "sequence",
        methods: Annotated[str | None, typer.Option(
            "--methods", help="only these controllers of the study, comma-separated (default: all)")] = None,
        trace: Annotated[Path | None, typer.Option(
            "--trace", help="also write each planner's per-replan trace, one Parquet per episode, into this "
                            "directory (resumable; docs/planner.md)")] = None,
        controller_backend: Annotated[str, typer.Option(
            "--controller-backend", help="torch: the planner in PyTorch; onnx: exported to OUT/onnx/ and run "
                                         "on onnxruntime (aquajepa.deploy, docs/deploy.md)")] = "torch",
        progress: Annotated[bool, typer.Option("--progress/--no-progress")] = True,
    ) -> None:
        """Run the paired closed-loop benchmark: every controller of a study on every scenario."""
        from aquajepa.benchmark.runner import run_study
        from aquajepa.parsing import parse_image_size, parse_seeds

        check_output_dir(out)
        if trace is not None:
            check_output_dir(trace, "--trace")
        workers = cap_workers(workers)
        try:
            size = parse_image_size(image_size) if image_size else None
            seed_list = parse_seeds(seeds)
            method_list = None
            if methods is not None:
                method_list = [m.strip() for m in methods.split(",") if m.strip()]
                if not method_list:
                    raise ValueError("--methods: give at least one controller of the study")
            table = run_study(models, study, out, replicates=replicates, image_size=size, seeds=seed_list,
                              methods=method_list, batch_size=batch_size, progress=progress,
                              torch_threads=threads, workers=workers, execution=execution, trace_dir=trace,
                              controller_backend=controller_backend)
        except ValueError as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(2) from None
        summary = table.groupby(["method", "seed"], sort=False).agg(
            runs=("success", "size"), success=("success", "sum"), final_error=("final_error", "mean"),
            clearance=("min_clearance", "mean"), collisions=("collision", "sum"))
        typer.echo(summary.to_string(float_format=lambda v: f"{v:.3f}"))
        typer.echo(f"{len(table)} episodes -> {out / 'episodes.parquet'}")

    @app.command("benchmark-plot")
    def benchmark_plot(
        results: Annotated[Path, typer.Option("--results", help="a benchmark --out directory")],
        scenario: Annotated[str, typer.Option("--scenario", help="scenario id, e.g. open_arc/j0.10/nominal/r0")],
        out: Annotated[Path, typer.Option("--out", help="picture path (.png, .pdf or .svg)")],
    ) -> None:
        """Top-down plot of one scenario with every controller's path, obstacles, goal and radius."""
        from aquajepa.benchmark.plots import plot_scenario

        check_output_file(out)
        try:
            plot_scenario(results, scenario, out)
        except ValueError as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(2) from None
        typer.echo(f"wrote {out}")

    @app.command("benchmark-video")
    def benchmark_video(
        study: Annotated[str, typer.Option("--study", help="ensemble or seedwise")],
        method: Annotated[str, typer.Option("--method", help="a controller of the study, e.g. aquajepa_base")],
        scenario: Annotated[str, typer.Option("--scenario", help="scenario id, e.g. open_arc/j0.10/nominal/r0")],
        out: Annotated[Path, typer.Option("--out", help="GIF path")],
        models: Annotated[Path | None, typer.Option("--models", help="checkpoint directory (not for reactive)")] = None,
        seed: Annotated[int, typer.Option("--seed", help="training seed; -1 = ensemble / reactive")] = -1,
        replicates: Annotated[int, typer.Option("--replicates", min=1)] = 5,
        image_size: Annotated[str | None, typer.Option("--image-size", help="HxW")] = None,
    ) -> None:
        """Episode video: camera, sonar and map side by side at every replan (animated GIF)."""
        from aquajepa.benchmark.plots import record_episode_video
        from aquajepa.parsing import parse_image_size
        from aquajepa.sim import factorial_scenarios

        check_output_file(out)
        try:
            chosen = [s for s in factorial_scenarios(replicates) if s.scenario_id == scenario]
            if not chosen:
                raise ValueError(f"unknown scenario {scenario!r} (with {replicates} replicates)")
            size = parse_image_size(image_size) if image_size else None
            record_episode_video(models, study, method, chosen[0], out, seed=seed, image_size=size)
        except ValueError as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(2) from None
        typer.echo(f"wrote {out}")
