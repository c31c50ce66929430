"""Command-line entry points of this stage (registered on the top-level ``aquajepa`` app)."""

from __future__ import annotations

from pathlib import Path

import typer

from aquajepa.cli_errors import check_output_dir, nonnegative_finite, positive_finite
from aquajepa.models.image_size import image_size_problem
from aquajepa.models.registry import DEFAULT_SEEDS


def parse_image_size(text: str) -> tuple[int, int]:
    """``"96x128"`` -> (96, 128); a clear typer error otherwise."""
    try:
        height, width = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"image size must look like 96x128, got {text!r}") from None
    problem = image_size_problem((height, width))
    if problem is not None:
        raise typer.BadParameter(problem)
    return height, width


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

    @app.command("train")
    def train(
        method: str = typer.Option(..., help="registry name (see `aquajepa methods`)"),
        data: Path = typer.Option(..., help="episode store (Zarr) with train/val splits"),
        out: Path = typer.Option(..., help="runs root; each run goes to OUT/<method>/seed<S>"),
        seed: list[int] = typer.Option(list(DEFAULT_SEEDS), help="training seed(s); repeat the option"),
        epochs: int = typer.Option(18, min=1, help="AdamW epochs (paper: 18)"),
        batch_size: int = typer.Option(64, min=1),
        image_size: str = typer.Option("96x128", help="model image size HxW"),
        lr: float = typer.Option(3e-4, callback=positive_finite),
        weight_decay: float = typer.Option(1e-4, callback=nonnegative_finite),
        amp: bool = typer.Option(True, help="bf16 autocast"),
        device: str = typer.Option("cpu"),
        threads: int = typer.Option(0, help="torch threads (0 = torch default)"),
        resume: bool = typer.Option(True, help="continue an interrupted run from its last epoch"),
        progress: bool = typer.Option(True, help="rich progress bar"),
    ) -> None:
        """Train one method for each seed; the selected checkpoint is written to OUT/<method>/seed<S>."""
        from aquajepa.models import registry

        try:
            registry.get(method)
        except ValueError as error:
            raise typer.BadParameter(str(error), param_hint="--method") from None
        size = parse_image_size(image_size)
        if not data.exists():
            raise typer.BadParameter(f"data store {data} does not exist", param_hint="--data")
        check_output_dir(out)

        from aquajepa.data.store import StoreError
        from aquajepa.data.windows import WindowDataset
        from aquajepa.train.trainer import NonFiniteLossError, train_method

        try:  # refuses a store lacking planned episodes or failing a checksum, naming the episodes
            train_set = WindowDataset(data, "train", image_size=size)
            val_set = WindowDataset(data, "val", image_size=size)
        except StoreError as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(code=2) from None
        for s in seed:
            run_dir = out / method / f"seed{s}"
            try:
                train_method(method, s, train_set, val_set, run_dir, epochs=epochs, batch_size=batch_size, lr=lr,
                             weight_decay=weight_decay, amp=amp, device=device, resume=resume,
                             progress=progress, num_threads=threads or None)
            except NonFiniteLossError as error:
                typer.echo(f"error: {error}", err=True)
                raise typer.Exit(code=3) from None
            typer.echo(f"{method} seed {s}: checkpoint {run_dir}")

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
        from aquajepa.evaluation.prediction import CONDITIONS, evaluate_prediction, summarize_prediction
        from aquajepa.train.checkpoint import CheckpointError, atomic_write, read_config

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
            atomic_write(out / f"{name}.parquet", lambda tmp, f=frame: f.to_parquet(tmp, index=False))
            atomic_write(out / f"{name}.csv", lambda tmp, f=frame: f.to_csv(tmp, index=False))
        typer.echo(summary.to_string(index=False))
        typer.echo(f"wrote {out / 'prediction.parquet'} ({len(results)} rows) and the summary")
