"""Per-replan traces of a study's planners (``aquajepa benchmark --trace DIR``, issue 14 item 2).

One Parquet per (controller, episode), one row per replan while the episode runs, written
through :mod:`aquajepa.atomic` beside a fingerprint of the controller's checkpoints::

    DIR/trace.json                                 what was asked (as the study's study.json)
    DIR/<method>/seed<S>/controller.json           fingerprint of the controller's checkpoints
    DIR/<method>/seed<S>/<scenario>.parquet        the episode's replans (its completion mark)

Columns (m/s, body frame; costs are the weighted terms of J, docs/planner.md "Cost"):
``time`` (s at the replan), ``scenario_id``, ``controller``, ``replan``, ``chosen`` and
``chosen_name`` (control/candidates.py ``candidate_names``), ``v_hat_{x,y,z}`` (the chosen
candidate's residual-corrected ensemble-mean prediction for the next replan: compare with the
next row's ``dvl_{x,y,z}``), ``dvl_{x,y,z}`` and ``dvl_valid`` (measured now; zeros while
invalid), ``residual_{x,y,z}``, ``v_star_{x,y,z}``, ``goal_{x,y,z}`` (the goal displacement in the
body frame, m) and ``goal_distance`` (its norm, m),
``cost_{velocity,near,effort,smoothness,uncertainty,total}`` of the chosen candidate,
``hold_index``, ``hold_name`` and ``hold_cost_total``: the cheapest constant candidate.
Replans after an obstacle contact (the episode has ended; the vehicle idles) are left out.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from aquajepa.atomic import atomic_write
from aquajepa.benchmark.shards import ShardStore
from aquajepa.benchmark.studies import REACTIVE, ControllerSpec

TRACE_MANIFEST = "trace.json"
AXES = ("x", "y", "z")


def traced(spec: ControllerSpec) -> bool:
    """Whether a controller has a planner to trace (the reactive controller has none)."""
    return spec.method != REACTIVE


def trace_store(trace_dir: str | Path) -> ShardStore:
    """The per-episode trace files of ``trace_dir`` (the shards' layout without ``shards/``)."""
    return ShardStore(Path(trace_dir), folder=".")


def episode_trace(records: Sequence[dict[str, np.ndarray]], index: int, trajectory: dict[str, np.ndarray],
                  scenario_id: str, controller: str):
    """The trace (pandas DataFrame, one row per replan) of environment ``index`` of a batch.

    ``records``: the controller's per-replan records (``PlannerController.trace_records``, each
    array with the batch's N leading); ``trajectory``: the episode's arrays from ``run_episodes``
    (replan steps, times, collisions).
    """
    import pandas as pd

    from aquajepa.control.candidates import candidate_names

    names = np.asarray(candidate_names())
    steps = np.asarray(trajectory["replan_steps"], dtype=int)
    # A replan at step r runs while no obstacle contact happened in steps < r (the collision rule).
    contact_before = np.concatenate([[False], np.cumsum(trajectory["collision"]) > 0])[steps]
    keep = ~contact_before
    column: dict[str, Any] = {
        "time": np.asarray(trajectory["time"], dtype=np.float64)[steps],
        "scenario_id": scenario_id, "controller": controller, "replan": np.arange(len(steps)),
    }
    stacked = {name: np.stack([r[name][index] for r in records]) for name in records[0]}
    column["chosen"] = stacked["chosen"].astype(np.int64)
    column["chosen_name"] = names[column["chosen"]]
    for name, prefix in (("v_hat", "v_hat"), ("dvl_velocity", "dvl"), ("residual", "residual"),
                         ("v_star", "v_star"), ("goal_body", "goal")):
        for axis, values in zip(AXES, stacked[name].T, strict=True):
            column[f"{prefix}_{axis}"] = values.astype(np.float64)
        if name == "dvl_velocity":
            column["dvl_valid"] = stacked["dvl_valid"].astype(bool)
    column["goal_distance"] = stacked["goal_distance"].astype(np.float64)
    for name in (n for n in stacked if n.startswith("cost_")):  # J's terms in order, then the total
        column[name] = stacked[name].astype(np.float64)
    column["hold_index"] = stacked["hold_index"].astype(np.int64)
    column["hold_name"] = names[column["hold_index"]]
    column["hold_cost_total"] = stacked["hold_cost_total"].astype(np.float64)
    frame = pd.DataFrame(column)
    return frame[keep].reset_index(drop=True)


def write_traces(store: ShardStore, spec: ControllerSpec, records: Sequence[dict[str, np.ndarray]],
                 results: Sequence) -> None:
    """Write the trace of every episode of a finished batch (``run_episodes`` results, in batch
    order) whose trace file is missing; each file is written atomically (its completion mark)."""
    for index, result in enumerate(results):
        sid = result.scenario.scenario_id
        if store.is_done(spec, sid):
            continue
        frame = episode_trace(records, index, result.trajectory, sid, spec.label)
        atomic_write(store.path(spec, sid, ".parquet"), functools.partial(frame.to_parquet, index=False))


def load_trace(trace_dir: str | Path, method: str, seed: int, scenario_id: str):
    """The trace of one episode (pandas DataFrame); ValueError naming it when there is none."""
    import pandas as pd

    path = trace_store(trace_dir).path(ControllerSpec(method, seed), scenario_id, ".parquet")
    if not path.is_file():
        raise ValueError(f"no trace for {method}/seed{seed} on {scenario_id} in {trace_dir}")
    return pd.read_parquet(path)
