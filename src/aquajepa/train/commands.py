"""Command-line entry points of this stage (registered on the top-level ``aquajepa`` app): ``aquajepa train``."""

from __future__ import annotations

from pathlib import Path

import typer

from aquajepa.cli_errors import check_output_dir, nonnegative_finite, positive_finite
from aquajepa.facts import TRAINING_SEEDS
from aquajepa.models.image_size import image_size_problem
from aquajepa.parsing import parse_image_size
from aquajepa.train.config import TrainConfig

RECIPE = TrainConfig()  # the option defaults


def image_size_option(text: str) -> tuple[int, int]:
    """``"96x128"`` -> (96, 128), a size the models accept (``aquajepa.models.image_size``); a clear typer error otherwise."""
    try:
        height, width = parse_image_size(text)
    except ValueError as error:
        raise typer.BadParameter(str(error)) from None
    problem = image_size_problem((height, width))
    if problem is not None:
        raise typer.BadParameter(problem)
    return height, width


def register(app: typer.Typer) -> None:
    """Add this stage's sub-commands to ``app``."""

    @app.command("train")
    def train(
        method: str = typer.Option(..., help="registry name (see `aquajepa methods`)"),
        data: Path = typer.Option(..., help="episode store (Zarr) with train/val splits"),
        out: Path = typer.Option(..., help="runs root; each run goes to OUT/<method>/seed<S>"),
        seed: list[int] = typer.Option(list(TRAINING_SEEDS), help="training seed(s); repeat the option"),
        epochs: int = typer.Option(RECIPE.epochs, min=1, help="AdamW epochs (paper: 18)"),
        batch_size: int = typer.Option(RECIPE.batch_size, min=1),
        image_size: str = typer.Option("96x128", help="model image size HxW"),
        learning_rate: float = typer.Option(RECIPE.learning_rate, "--lr", callback=positive_finite),
        weight_decay: float = typer.Option(RECIPE.weight_decay, callback=nonnegative_finite),
        amp: bool = typer.Option(RECIPE.amp, help="bf16 autocast"),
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
        size = image_size_option(image_size)
        if not data.exists():
            raise typer.BadParameter(f"data store {data} does not exist", param_hint="--data")
        check_output_dir(out)

        from aquajepa.data.store import StoreError
        from aquajepa.data.windows import WindowDataset
        from aquajepa.train.trainer import NonFiniteLossError, train_method

        try:
            recipe = TrainConfig(epochs=epochs, batch_size=batch_size, learning_rate=learning_rate,
                                 weight_decay=weight_decay, amp=amp)
        except ValueError as error:
            raise typer.BadParameter(str(error)) from None

        try:  # refuses a store lacking planned episodes or failing a checksum, naming the episodes
            train_set = WindowDataset(data, "train", image_size=size)
            val_set = WindowDataset(data, "val", image_size=size)
        except StoreError as error:
            typer.echo(f"error: {error}", err=True)
            raise typer.Exit(code=2) from None
        for s in seed:
            run_dir = out / method / f"seed{s}"
            try:
                train_method(method, s, train_set, val_set, run_dir, recipe, device=device, resume=resume,
                             progress=progress, num_threads=threads or None)
            except NonFiniteLossError as error:
                typer.echo(f"error: {error}", err=True)
                raise typer.Exit(code=3) from None
            typer.echo(f"{method} seed {s}: checkpoint {run_dir}")
