"""Command-line entry points of this stage (registered on the top-level ``aquajepa`` app)."""

from __future__ import annotations

from pathlib import Path

import typer


def register(app: typer.Typer) -> None:
    """Add this stage's sub-commands to ``app``."""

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
