"""Command-line entry points of this stage (registered on the top-level ``aquajepa`` app):
``aquajepa evaluate-prediction`` and ``aquajepa report``."""

from __future__ import annotations

import functools
from pathlib import Path

import typer

from aquajepa.cli_errors import check_output_dir


def find_checkpoints(paths: list[Path]) -> list[Path]:
    """Checkpoint directories among ``paths``: each path itself if it holds a config.json, else
    every directory below it that holds config.json and model.safetensors (sorted)."""
    found: list[Path] = []
    for path in paths:
        if not path.exists():
            raise typer.BadParameter(f"checkpoint path {path} does not exist")
        if (path / "config.json").is_file():
            found.append(path)
            continue
        found += sorted(p.parent for p in path.rglob("config.json") if (p.parent / "model.safetensors").is_file())
    if not found:
        raise typer.BadParameter(f"no checkpoint directories (config.json + model.safetensors) under {paths}")
    return found


def register(app: typer.Typer) -> None:
    """Add this stage's sub-commands to ``app``."""

    @app.command("evaluate-prediction")
    def evaluate_prediction_command(
        checkpoints: list[Path] = typer.Option(..., "--checkpoint", help="checkpoint dir or a root to search; repeat"),
        data: Path = typer.Option(..., help="episode store (Zarr)"),
        out: Path = typer.Option(..., help="output directory for prediction.{parquet,csv} and the summary"),
        split: str = typer.Option("test", help="held-out split"),
        condition: list[str] = typer.Option(None, help="sensor intervention(s); default: all five"),
        batch_size: int = typer.Option(128, min=1),
        device: str = typer.Option("cpu"),
    ) -> None:
        """Held-out five-step prediction metrics per method, seed and sensor condition."""
        from aquajepa.atomic import atomic_write
        from aquajepa.evaluation.prediction import CONDITIONS, evaluate_prediction, summarize_prediction
        from aquajepa.train.checkpoint import CheckpointError, read_config

        check_output_dir(out)
        conditions = condition or list(CONDITIONS)
        unknown = [c for c in conditions if c not in CONDITIONS]
        if unknown:
            raise typer.BadParameter(f"unknown condition(s) {unknown}; known: {', '.join(CONDITIONS)}")
        dirs = find_checkpoints(checkpoints)
        try:
            sizes = {tuple(read_config(d)["image_size"]) for d in dirs}
        except CheckpointError as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(code=2) from None
        if len(sizes) != 1:
            raise typer.BadParameter(f"checkpoints disagree on image size: {sorted(sizes)}")

        from aquajepa.data.windows import WindowDataset

        dataset = WindowDataset(data, split, image_size=sizes.pop())
        results = evaluate_prediction(dirs, dataset, conditions=conditions, batch_size=batch_size, device=device)
        summary = summarize_prediction(results)
        for name, frame in (("prediction", results), ("prediction_summary", summary)):
            atomic_write(out / f"{name}.parquet", functools.partial(frame.to_parquet, index=False))
            atomic_write(out / f"{name}.csv", functools.partial(frame.to_csv, index=False))
        typer.echo(summary.to_string(index=False))
        typer.echo(f"wrote {out / 'prediction.parquet'} ({len(results)} rows) and the summary")

    @app.command("report")
    def report(
        run_dir: Path = typer.Argument(..., help="Run directory (closed_loop/, prediction/, manifest.json)."),
        draws: int = typer.Option(10_000, "--draws", min=1, help="Bootstrap draws per interval."),
        seed: int = typer.Option(0, "--seed", help="Bootstrap generator seed."),
    ) -> None:
        """Write RUN_DIR/report/index.html (self-contained) with every table and figure."""
        from aquajepa.evaluation.report import ReportInputError, write_report

        try:
            index = write_report(run_dir, n_draws=draws, seed=seed)
        except ReportInputError as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(code=2) from error
        except ValueError as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(code=1) from error
        typer.echo(str(index))
