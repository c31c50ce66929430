"""Atomic file writes shared by every stage: a reader never sees a half-written file."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path


def atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """Run ``write(tmp_path)`` on a temporary file next to ``path``, then rename it over ``path``.

    The temporary name is ``.<name>.*.tmp`` so that resumable stages can sweep torn leftovers.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# Temporary names a killed write can leave behind: this module's ``.<name>.<random>.tmp``, and
# ``.tmp<6 random>`` from safetensors, which writes through its own temporary file and renames it.
TORN_PATTERNS = (".*.tmp", ".tmp??????")


def remove_torn_temporaries(directory: Path) -> list[Path]:
    """Delete the torn temporary files (``TORN_PATTERNS``) below ``directory`` recursively; return them.

    A temporary still there is a write that a kill interrupted; callers sweep a directory that
    only they write (a job's work directory, a training run being resumed).
    """
    found = {p for pattern in TORN_PATTERNS for p in Path(directory).rglob(pattern)}
    removed = sorted(p for p in found if p.is_file() and not p.is_symlink())
    for path in removed:
        path.unlink()
    return removed
