"""Resumable per-episode storage of a study.

On disk (a study's ``out_dir``)::

    study.json                                   what was asked (study, image size, scenario ids)
    shards/<method>/seed<S>/controller.json      fingerprint of the controller's checkpoints
    shards/<method>/seed<S>/<scenario>.parquet   one row per finished episode (the completion mark)
    shards/<method>/seed<S>/<scenario>.npz       its trajectory
    episodes.parquet                             every finished row of the study, rebuilt at the end

Each shard is written to a temporary name and renamed, trajectory first; a rerun skips scenarios
whose row exists, so a killed run restarts where it stopped and duplicates nothing.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from aquajepa.atomic import atomic_write, atomic_write_json
from aquajepa.benchmark.studies import ControllerSpec

RECORD_COLUMNS = ("study", "method", "seed", "scenario_id", "layout", "jerlov", "regime", "replicate", "cell",
                  "success", "final_error", "mean_error", "collision", "seabed_contact", "min_clearance", "command_tv",
                  "wall_time")
SHARDS_DIR = "shards"


def shard_name(scenario_id: str) -> str:
    """File-name stem of a scenario's shard (``/`` -> ``__``)."""
    return scenario_id.replace("/", "__")


def scenario_id_of(stem: str) -> str:
    """Inverse of :func:`shard_name`."""
    return stem.replace("__", "/")


def controller_fingerprint(spec: ControllerSpec) -> dict[str, Any]:
    """What identifies a controller's results: method, seed and a SHA-256 of each checkpoint's
    config and metrics (they differ between trainings), so a resume never mixes two models."""
    checkpoints = {}
    for directory in spec.checkpoints:
        digest = hashlib.sha256()
        for name in ("config.json", "metrics.json"):
            file = Path(directory) / name
            digest.update(file.read_bytes() if file.is_file() else b"")
        checkpoints[Path(directory).name] = digest.hexdigest()
    return {"method": spec.method, "seed": spec.seed, "checkpoints": checkpoints}


class ShardStore:
    """Per-(controller, scenario) shards under ``out_dir/shards``, plus each controller's fingerprint.

    ``folder``: the sub-folder of ``out_dir`` holding them (``"."``: ``out_dir`` itself, the
    per-replan traces of :mod:`aquajepa.benchmark.trace`).
    """

    def __init__(self, out_dir: Path, folder: str = SHARDS_DIR) -> None:
        self.root = Path(out_dir) / folder

    def _controller_file(self, spec: ControllerSpec) -> Path:
        return self.root / spec.method / f"seed{spec.seed}" / "controller.json"

    def check_controller(self, spec: ControllerSpec, fingerprint: dict[str, Any]) -> None:
        """ValueError if this controller's finished shards came from other checkpoints."""
        path = self._controller_file(spec)
        if path.is_file() and json.loads(path.read_text()) != fingerprint:
            raise ValueError(f"{path.parent} holds results of other {spec.label} checkpoints; "
                             "use another --out directory")

    def write_controller(self, spec: ControllerSpec, fingerprint: dict[str, Any]) -> None:
        path = self._controller_file(spec)
        if not path.is_file():
            atomic_write_json(path, fingerprint, indent=1)

    def path(self, spec: ControllerSpec, scenario_id: str, suffix: str) -> Path:
        # Appended, not Path.with_suffix: scenario ids contain dots ("j0.10").
        return self.root / spec.method / f"seed{spec.seed}" / f"{shard_name(scenario_id)}{suffix}"

    def is_done(self, spec: ControllerSpec, scenario_id: str) -> bool:
        return self.path(spec, scenario_id, ".parquet").is_file()

    def write(self, spec: ControllerSpec, row: dict[str, Any], trajectory: dict[str, np.ndarray]) -> None:
        import pandas as pd

        def write_npz(tmp: Path) -> None:
            with tmp.open("wb") as handle:
                np.savez_compressed(handle, **trajectory)  # type: ignore[arg-type]  # numpy's stub: one flag

        atomic_write(self.path(spec, row["scenario_id"], ".npz"), write_npz)
        frame = pd.DataFrame([row], columns=list(RECORD_COLUMNS))
        atomic_write(self.path(spec, row["scenario_id"], ".parquet"), lambda tmp: frame.to_parquet(tmp, index=False))

    def rows(self, specs: Sequence[ControllerSpec], scenario_ids: Sequence[str]):
        """Every finished row of these controllers on these scenarios (a pandas DataFrame, in that order)."""
        import pandas as pd

        frames = [pd.read_parquet(self.path(spec, sid, ".parquet"))
                  for spec in specs for sid in scenario_ids if self.is_done(spec, sid)]
        if not frames:
            return pd.DataFrame(columns=list(RECORD_COLUMNS))
        return pd.concat(frames, ignore_index=True)


def load_trajectory(out_dir: str | Path, method: str, seed: int, scenario_id: str) -> dict[str, np.ndarray]:
    """The saved trajectory of one episode (arrays as written by :func:`~aquajepa.control.rollout.run_episodes`)."""
    path = Path(out_dir) / SHARDS_DIR / method / f"seed{seed}" / f"{shard_name(scenario_id)}.npz"
    if not path.is_file():
        raise ValueError(f"no trajectory for {method}/seed{seed} on {scenario_id} in {out_dir}")
    with np.load(path) as data:
        return {key: data[key] for key in data.files}
