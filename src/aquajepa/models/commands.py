"""Command-line entry points of this stage (registered on the top-level ``aquajepa`` app)."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add this stage's sub-commands to ``app``."""
