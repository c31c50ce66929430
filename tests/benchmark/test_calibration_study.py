"""The calibration study in the study runner: the diagnostic controllers without checkpoints, the
oracle on environments the runner builds for it, its batches, and the CLI's models rule."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from aquajepa.benchmark.plan import plan_batches
from aquajepa.benchmark.runner import run_study
from aquajepa.benchmark.shards import RECORD_COLUMNS, load_trajectory
from aquajepa.benchmark.studies import BATCH_LIMITS, ControllerSpec, study_controllers
from aquajepa.cli import app
from aquajepa.sim import factorial_scenarios


def test_calibration_study_runs_blind_reactive_and_oracle_without_models(tmp_path):
    scenario = replace(next(s for s in factorial_scenarios(1) if s.scenario_id == "east_corridor/j0.10/shifted/r0"),
                       duration=1.5)
    out = tmp_path / "calibration"
    table = run_study(None, "calibration", out, scenarios=[scenario], image_size=(32, 40), progress=False)
    assert list(table.columns) == list(RECORD_COLUMNS)
    assert list(table["method"]) == ["blind", "reactive", "oracle"]
    assert set(table["study"]) == {"calibration"} and set(table["seed"]) == {-1}
    chosen = {m: load_trajectory(out, m, -1, scenario.scenario_id)["chosen_candidate"] for m in table["method"]}
    # The planner chose among the oracle's exact rollouts (which need the env the runner built for
    # it: an unbound oracle refuses to score); the model-free laws choose no candidate.
    assert chosen["oracle"].shape == (3,) and (chosen["oracle"] >= 0).all()
    assert (chosen["blind"] == -1).all() and (chosen["reactive"] == -1).all()
    paths = {m: load_trajectory(out, m, -1, scenario.scenario_id)["position"] for m in table["method"]}
    np.testing.assert_array_equal(paths["blind"][0], paths["oracle"][0])  # the same world and start
    assert not np.array_equal(paths["blind"][-1], paths["oracle"][-1])  # but different controllers


def test_calibration_controllers_need_no_checkpoints_and_learned_ones_do(tmp_path):
    specs = study_controllers(None, "calibration")
    assert [(s.method, s.seed, s.checkpoints) for s in specs] == [("blind", -1, ()), ("reactive", -1, ()),
                                                                  ("oracle", -1, ())]
    with pytest.raises(ValueError, match="'ensemble' study needs a models directory"):
        study_controllers(None, "ensemble")
    result = CliRunner().invoke(app, ["benchmark", "--study", "seedwise", "--out", str(tmp_path / "x")])
    assert result.exit_code == 2 and "needs a models directory" in result.output
    assert not (tmp_path / "x").exists()


def test_the_oracle_runs_in_small_batches():
    scenarios = factorial_scenarios(1)[:8]
    plan = plan_batches([ControllerSpec("blind", -1), ControllerSpec("oracle", -1)], scenarios, None,
                        lambda spec, sid: False)
    assert [(spec.method, len(batch)) for spec, batch in plan] == [
        ("blind", 8), ("oracle", BATCH_LIMITS["oracle"]), ("oracle", 8 - BATCH_LIMITS["oracle"])]
    small = plan_batches([ControllerSpec("oracle", -1)], scenarios, 3, lambda spec, sid: False)
    assert [len(batch) for _, batch in small] == [3, 3, 2]  # a smaller batch_size still rules
