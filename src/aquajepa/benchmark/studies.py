"""The study registry: which controllers each closed-loop study runs, with which checkpoints.

The one list of studies and their controllers; the pipeline's presets validate against it.
Light on purpose (no torch, no simulator): the preset validator imports it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from aquajepa.facts import FACTORIAL_CELLS, TRAINING_SEEDS

STUDIES: dict[str, tuple[str, ...]] = {
    "ensemble": ("reactive", "state_only", "aquajepa_base", "supervised", "recurrent", "aquajepa_robust"),
    "seedwise": ("aquajepa_base", "aquajepa_c", "aquajepa_s", "state_only", "supervised_nodrop",
                 "recurrent_nodrop"),
    # The benchmark's calibration (docs/benchmark-calibration.md): the non-learned diagnostic
    # controllers, a floor and a ceiling around the reactive law; not methods of the paper, so a
    # study of their own, kept out of the paper's tables.
    "calibration": ("blind", "reactive", "oracle"),
}
REACTIVE = "reactive"  # the paper's controller without a learned model (never trained)
BLIND, ORACLE = "blind", "oracle"  # the diagnostic controllers (aquajepa.benchmark.diagnostics)
NON_LEARNED = (REACTIVE, BLIND, ORACLE)  # controllers without checkpoints or training seeds
ENSEMBLE_SEED = -1  # the seed column of ensembles and the non-learned controllers
# Environments per lockstep batch, at most, of a controller: the oracle rolls every candidate out
# in copies of each environment's world one environment after the other (nothing to batch) and
# holds up to 59 world copies per environment (about 45 MB resident), so its batches stay small.
BATCH_LIMITS: dict[str, int] = {ORACLE: 6}


@dataclass(frozen=True)
class ControllerSpec:
    """One closed-loop controller of a study: a method with its checkpoints (none for the non-learned
    ones), how its planner runs a chosen candidate (``execution``, see
    ``control.planner.select_sequence``) and, for the ``onnx`` controller backend, the export folder
    its planner runs from (``onnx_dir``; None = the torch planner)."""

    method: str
    seed: int
    checkpoints: tuple[Path, ...] = ()
    execution: str = "sequence"
    onnx_dir: Path | None = None

    @property
    def label(self) -> str:
        return self.method if self.seed == ENSEMBLE_SEED else f"{self.method}/seed{self.seed}"


def _check_study(study: str) -> None:
    if study not in STUDIES:
        raise ValueError(f"unknown study {study!r}; choose one of {', '.join(STUDIES)}")


def controller_keys(study: str, seeds: Sequence[int] = TRAINING_SEEDS,
                    methods: Sequence[str] | None = None) -> list[tuple[str, int]]:
    """(method, seed) of every controller of ``study`` (seed -1 for ensembles and the non-learned ones).

    Raises ValueError for an unknown study or a method that is not part of it.
    """
    _check_study(study)
    if methods is not None:
        unknown = sorted(set(methods) - set(STUDIES[study]))
        if unknown:
            raise ValueError(f"method(s) {unknown} are not in the {study!r} study ({', '.join(STUDIES[study])})")
    keys = []
    for method in STUDIES[study]:
        if methods is not None and method not in methods:
            continue
        if method in NON_LEARNED or study == "ensemble":
            keys.append((method, ENSEMBLE_SEED))
        else:
            keys += [(method, int(s)) for s in seeds]
    return keys


def study_controllers(models_dir: str | Path | None, study: str, seeds: Sequence[int] = TRAINING_SEEDS,
                      methods: Sequence[str] | None = None) -> list[ControllerSpec]:
    """The controllers of ``study`` (or its ``methods``) with checkpoint dirs ``models_dir/<method>/seed<S>``.

    Raises ValueError for an unknown study or method, a missing models directory or checkpoint dir.
    """
    keys = controller_keys(study, seeds, methods)
    learned = [method for method, _ in keys if method not in NON_LEARNED]
    if learned:
        if models_dir is None:
            raise ValueError(f"the {study!r} study needs a models directory (checkpoints of {', '.join(learned)})")
        if not Path(models_dir).is_dir():
            raise ValueError(f"models directory {models_dir} does not exist")
    specs = []
    for method, seed in keys:
        if method in NON_LEARNED:
            specs.append(ControllerSpec(method, ENSEMBLE_SEED))
            continue
        assert models_dir is not None  # checked above for every learned controller
        members = seeds if seed == ENSEMBLE_SEED else (seed,)
        specs.append(ControllerSpec(method, seed, tuple(Path(models_dir) / method / f"seed{s}" for s in members)))
    missing = [str(c) for spec in specs for c in spec.checkpoints if not c.is_dir()]
    if missing:
        raise ValueError(f"missing checkpoint directories: {', '.join(missing)}")
    return specs


def study_size(study: str, replicates: int = 5, seeds: Sequence[int] = TRAINING_SEEDS) -> int:
    """Number of closed-loop runs: 720 (ensemble), 2,160 (seed-wise) or 360 (calibration) at 5 replicates."""
    count = len(controller_keys(study, seeds))
    return int(math.prod((count, FACTORIAL_CELLS * replicates)))
