"""Command-line entry points of this stage (registered on the top-level ``aquajepa`` app)."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add this stage's sub-commands to ``app``."""

    @app.command("methods")
    def methods() -> None:
        """List the trained methods and ablations, one line each."""
        from aquajepa.models.registry import METHODS

        for config in METHODS.values():
            typer.echo(config.summary())
