"""The one rich progress bar of the long-running stages (collection, training, the closed loop)."""

from __future__ import annotations

from typing import Any


def count_bar(label: str, *extra_columns: str, enabled: bool = True) -> Any:
    """A ``rich.progress.Progress``: ``label`` (a rich text template such as ``"{task.description}"``),
    bar, done/total, elapsed, remaining, then one text column per template in ``extra_columns``
    (e.g. ``"loss {task.fields[loss]}"``). Disabled (draws nothing) when ``enabled`` is False."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(TextColumn(label), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    TimeRemainingColumn(), *(TextColumn(c) for c in extra_columns), disable=not enabled)
