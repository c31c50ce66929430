"""What a ``reproduce`` run directory is, and the refusal of any other folder as ``--out``.

A run directory is marked by ``RUN/.aquajepa-run``, written before anything else; runs made before
the marker are recognised by their manifest (``RUN/manifest.json`` with the preset and the jobs).
A non-empty folder that is neither (an episode store, a user's own files) is refused untouched:
the run would otherwise replace its ``manifest.json`` and ``preset.yaml``.
"""

from __future__ import annotations

import json
from pathlib import Path

from aquajepa.atomic import atomic_write_text

RUN_MARKER = ".aquajepa-run"
RUN_LOCK = ".lock"  # the driver's lock (``commands.run_dir_lock``); alone it does not make a folder a run
RUN_MANIFEST = "manifest.json"


class NotARunDir(ValueError):
    """``--out`` is a non-empty folder (or a file) that is not an aquajepa run: nothing of it is touched."""


def is_run_dir(run_dir: Path) -> bool:
    """True for a folder made by ``reproduce``: it has the run marker, or (runs made before the marker)
    a run manifest, which records the preset and the jobs (an episode store's manifest does not)."""
    if (run_dir / RUN_MARKER).is_file():
        return True
    try:
        manifest = json.loads((run_dir / RUN_MANIFEST).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(manifest, dict) and {"preset", "jobs", "config_hash"} <= manifest.keys()


def claim_run_dir(run_dir: Path) -> None:
    """Make ``run_dir`` a run directory (created if needed, marked) unless it holds something else.

    Raises :class:`NotARunDir` naming what is there when ``run_dir`` is a file, or a non-empty
    folder that is not an aquajepa run (an episode store, a user's own files): then nothing in it
    is created, moved or overwritten.
    """
    if run_dir.exists() and not run_dir.is_dir():
        raise NotARunDir(f"{run_dir} is not an aquajepa run: it is a file; use an empty or new --out")
    entries = sorted(run_dir.iterdir()) if run_dir.is_dir() else []
    if any(e.name != RUN_LOCK for e in entries) and not is_run_dir(run_dir):
        names = [e.name + ("/" if e.is_dir() else "") for e in entries if e.name != RUN_LOCK]
        shown = ", ".join(names[:8]) + (", ..." if len(names) > 8 else "")
        kind = " (an aquajepa episode store)" if _is_episode_store(run_dir) else ""
        raise NotARunDir(f"{run_dir} is not an aquajepa run{kind}: it holds {shown}; use an empty or new --out "
                         "(nothing was changed)")
    run_dir.mkdir(parents=True, exist_ok=True)
    if not (run_dir / RUN_MARKER).exists():
        atomic_write_text(run_dir / RUN_MARKER, json.dumps({"format": "aquajepa-run", "schema_version": 1}) + "\n")


def _is_episode_store(path: Path) -> bool:
    from aquajepa.data.store import STORE_FORMAT

    try:
        return json.loads((path / RUN_MANIFEST).read_text()).get("format") == STORE_FORMAT
    except (OSError, ValueError, AttributeError):
        return False
