"""Scenario plans of a study: factorial ids, a preset's selection of scenarios, lockstep batches."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

from aquajepa.benchmark.studies import BATCH_LIMITS, ControllerSpec
from aquajepa.facts import REGIMES

if TYPE_CHECKING:
    from aquajepa.sim.scenarios import Scenario


def scenario_factors(scenario: Scenario) -> dict[str, Any]:
    """layout, jerlov, regime, replicate and cell of a factorial scenario (id ``layout/jX/regime/rK``)."""
    parts = scenario.scenario_id.split("/")
    if len(parts) != 4 or not parts[3].startswith("r") or parts[2] not in REGIMES:
        raise ValueError(f"scenario_id {scenario.scenario_id!r} is not a factorial id 'layout/jX.XX/regime/rK'")
    return {"layout": scenario.layout, "jerlov": float(scenario.jerlov), "regime": parts[2],
            "replicate": int(parts[3][1:]), "cell": "/".join(parts[:3])}


def select_scenarios(replicates: int, layouts: Sequence[str], jerlov: Sequence[float], regimes: Sequence[str],
                     duration: float, shard: int = 0, shards: int = 1) -> list[Scenario]:
    """The factorial scenarios of these layouts x Jerlov levels x regimes x replicates, each shortened
    to ``duration`` s, then every ``shards``-th one from ``shard`` (one task's share).

    Raises ValueError when the factors select no scenario.
    """
    from aquajepa.sim import factorial_scenarios

    chosen = []
    for scenario in factorial_scenarios(replicates):
        factors = scenario_factors(scenario)
        if (factors["layout"] in layouts and factors["regime"] in regimes
                and any(abs(factors["jerlov"] - j) < 1e-9 for j in jerlov)):
            chosen.append(dataclasses.replace(scenario, duration=duration))
    if not chosen:
        raise ValueError("closed_loop: the preset's layouts, jerlov and regimes select no scenario")
    return chosen[shard::shards]


def plan_batches(specs: Sequence[ControllerSpec], scenarios: Sequence[Scenario], batch_size: int | None,
                 is_done: Callable[[ControllerSpec, str], bool]) -> list[tuple[ControllerSpec, list[Scenario]]]:
    """The (controller, batch) units still to run: fixed chunks of ``batch_size`` scenarios (default
    all; at most the controller's ``BATCH_LIMITS`` entry), in controller order; a chunk is kept
    whole if any of its episodes is not done.

    Batches are fixed chunks and a chunk that lost any episode is rerun whole: batched (bf16)
    inference then never depends on which episodes a killed run had finished, so a resumed study
    is bit-identical to an uninterrupted one.
    """
    plan = []
    for spec in specs:
        size = min(batch_size or len(scenarios), BATCH_LIMITS.get(spec.method, len(scenarios)))
        chunks = [list(scenarios[i:i + size]) for i in range(0, len(scenarios), size)]
        plan += [(spec, chunk) for chunk in chunks if any(not is_done(spec, s.scenario_id) for s in chunk)]
    return plan
