"""Synthetic inputs in the exact schemas the report reads (tests, benchmarks, demos).

Nothing here is a result: the numbers are drawn from a seeded generator with effects the caller
chooses, so statistics code can be checked against a known truth.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import pandas as pd

from aquajepa.benchmark.studies import STUDIES
from aquajepa.evaluation.stats import LAYOUT_ORDER, REGIME_ORDER
from aquajepa.facts import JERLOV_LEVELS, SENSOR_CONDITIONS, TRAINING_SEEDS

ENSEMBLE_METHODS = STUDIES["ensemble"]
SEEDWISE_METHODS = STUDIES["seedwise"]
SEEDWISE_SEEDS = TRAINING_SEEDS
CONDITIONS = SENSOR_CONDITIONS
PREDICTION_METHODS = ("state_only", "aquajepa_base", "supervised", "recurrent", "aquajepa_robust",
                      "wo_ema", "wo_margin", "wo_masks", "wo_modality_dropout")


def scenario_table(replicates: int = 5, layouts: Sequence[str] = LAYOUT_ORDER,
                   jerlovs: Sequence[float] = JERLOV_LEVELS,
                   regimes: Sequence[str] = REGIME_ORDER) -> pd.DataFrame:
    """The factorial design: one row per scenario with scenario_id, layout, jerlov, regime,
    replicate and cell, ids formatted like ``open_arc/j0.10/nominal/r0``."""
    rows = []
    for layout in layouts:
        for jerlov in jerlovs:
            for regime in regimes:
                cell = f"{layout}/j{jerlov:.2f}/{regime}"
                for r in range(replicates):
                    rows.append({"scenario_id": f"{cell}/r{r}", "layout": layout, "jerlov": jerlov,
                                 "regime": regime, "replicate": r, "cell": cell})
    return pd.DataFrame(rows)


def synthetic_closed_loop(methods: Sequence[str] = ENSEMBLE_METHODS, seeds: Sequence[int] = (-1,),
                          replicates: int = 5, study: str = "ensemble",
                          method_offsets: Mapping[str, float] | None = None, noise: float = 0.25,
                          random: int = 0) -> pd.DataFrame:
    """Per-episode closed-loop records (docs/interfaces.md schema) with known method effects.

    final_error = scenario difficulty (shared by every method: the pairing) + method offset (m)
    + independent noise (sd ``noise`` m), floored at 0.02 m; success = final_error <= 1 m.
    """
    rng = np.random.default_rng(random)
    offsets = {m: 0.0 for m in methods} | dict(method_offsets or {})
    scenarios = scenario_table(replicates)
    difficulty = (0.35 + 0.08 * scenarios["jerlov"].to_numpy() / 0.1
                  + np.where(scenarios["regime"] == "shifted", 0.55, 0.0)
                  + rng.gamma(2.0, 0.12, len(scenarios)))
    frames = []
    for seed in seeds:
        seed_shift = rng.normal(0.0, 0.05)
        for method in methods:
            error = np.maximum(difficulty + offsets[method] + seed_shift
                               + rng.normal(0.0, noise, len(scenarios)), 0.02)
            frame = scenarios.copy()
            frame.insert(0, "seed", seed)
            frame.insert(0, "method", method)
            frame.insert(0, "study", study)
            frame["success"] = error <= 1.0
            frame["final_error"] = error
            frame["mean_error"] = error + rng.uniform(1.0, 3.0, len(scenarios))
            frame["collision"] = rng.random(len(scenarios)) < 0.01
            frame["min_clearance"] = rng.uniform(0.2, 1.5, len(scenarios))
            frame["command_tv"] = rng.uniform(5.0, 20.0, len(scenarios))
            frame["wall_time"] = rng.uniform(1.0, 3.0, len(scenarios))
            frames.append(frame)
    return pd.DataFrame(pd.concat(frames, ignore_index=True))


def synthetic_prediction_metrics(methods: Sequence[str] = PREDICTION_METHODS,
                                 seeds: Sequence[int] = SEEDWISE_SEEDS, random: int = 0) -> pd.DataFrame:
    """Prediction metrics, one row per (method, seed, condition), in the report's input schema."""
    rng = np.random.default_rng(random)
    rows = []
    for method in methods:
        # Methods trained without modality dropout degrade when the camera vanishes.
        fragile = method in ("wo_modality_dropout", "aquajepa_base", "supervised", "recurrent")
        for seed in seeds:
            for condition in CONDITIONS:
                penalty = 2.5 if fragile and "camera" in condition else 1.0
                penalty *= 1.15 if "dvl" in condition else 1.0
                rows.append({
                    "method": method, "seed": seed, "condition": condition,
                    "velocity_mae": 0.003 * penalty * rng.uniform(0.9, 1.1),
                    "sonar_mae": 0.006 * rng.uniform(0.8, 1.2),
                    "latent_cosine_error": 0.05 * rng.uniform(0.8, 1.2),
                    "action_rank": rng.uniform(0.3, 0.7),
                    "no_action_gap": rng.normal(0.01, 0.005),
                })
    return pd.DataFrame(rows)
