"""The exported planner decides as the torch planner: a recorded smoke closed loop, replayed.

The torch planner (``PlannerController``: bf16 autocast encoders, as in every closed-loop run)
drives eight short factorial scenarios with a DVL-loss window; every replan's observation, goal,
DVL flag, chosen candidate and costs are recorded. :class:`OnnxPlanner` (float32) then replays
the same observations in order, carrying its own state. Tolerances (docs/deploy.md):

* decisions: the same candidate (or an identical command sequence: at rest the neutral and
  previous holds coincide) on >= 99 % of replans;
* costs: |J_onnx - J_torch| <= 0.02 against the bf16 planner (the encoders' bf16 rounding of the
  latent), <= 1e-5 against the same planner in float32 (the graphs' own error).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from deploy_fixtures import IMAGE, METHOD, SEEDS

from aquajepa.control.candidates import PrimitiveBasis
from aquajepa.control.planner import EnsemblePredictor
from aquajepa.control.rollout import PlannerController, load_checked_model, run_episodes
from aquajepa.deploy import OnnxPlanner
from aquajepa.sim import SensorConfig, factorial_scenarios

pytestmark = pytest.mark.slow  # a recorded closed loop / a study, and exports: tens of seconds

BF16_COST_TOLERANCE = 0.02
FP32_COST_TOLERANCE = 1e-5
MIN_AGREEMENT = 0.99


class Float32Ensemble(EnsemblePredictor):
    """The ensemble with the encoders in float32 (``amp=False``): the graphs' own precision."""

    def __call__(self, inputs, candidates, dt):
        import torch

        with torch.inference_mode():
            outputs = [m.predict_candidates(inputs, candidates, dt, amp=False) for m in self.models]
        return {k: torch.stack([o[k].float() for o in outputs]) for k in ("dv", "sonar_profile")}


def record_closed_loop(controller: PlannerController, scenarios, sensors) -> list[dict]:
    """Run the loop and return, per replan, the controller's inputs and the planner's result."""
    replans: list[dict] = []
    act, plan = controller.act, controller.planner.plan

    def recording_plan(*args, **kwargs):
        result = plan(*args, **kwargs)
        replans[-1]["result"] = result
        return result

    def recording_act(obs, goal_body, dvl_valid):
        replans.append({"obs": {k: np.array(v) for k, v in obs.items()}, "goal_body": goal_body.copy(),
                        "dvl_valid": np.array(dvl_valid)})
        return act(obs, goal_body, dvl_valid)

    controller.planner.plan, controller.act = recording_plan, recording_act
    run_episodes(controller, scenarios, sensors)
    return replans


def replay(planner: OnnxPlanner, replans: list[dict]) -> tuple[np.ndarray, np.ndarray, float]:
    """Agreement per (replan, env), the max |cost difference| per replan, and the fraction of DVL-lost rows."""
    planner.reset(len(replans[0]["goal_body"]))
    same, worst = [], []
    for step in replans:
        obs, torch_result = step["obs"], step["result"]
        ours = planner.plan(obs["camera"], obs["sonar"], obs["proprio"], step["goal_body"], step["dvl_valid"],
                            mask=obs["mask"])
        theirs = torch_result.best_index.numpy()
        rows = np.arange(len(theirs))
        identical = np.all(np.abs(ours.commands - torch_result.commands.numpy()) <= 1e-6, axis=(1, 2))
        same.append((ours.best_index == theirs) | identical)
        worst.append(float(np.max(np.abs(ours.costs - torch_result.costs.numpy()))))
        assert np.all(ours.costs[rows, ours.best_index] <= ours.costs.min(axis=1))
    lost = float(np.mean([~s["dvl_valid"] for s in replans]))
    return np.concatenate(same), np.asarray(worst), lost


@pytest.fixture(scope="module")
def loop_setup(trained_models):
    models = [load_checked_model(trained_models / METHOD / f"seed{s}", METHOD) for s in SEEDS]
    chosen = [s for s in factorial_scenarios(1)][::3][:8]
    scenarios = [replace(s, duration=7.5, dvl_loss_windows=((2.0, 4.0),)) for s in chosen]
    return models, scenarios, SensorConfig(image_height=IMAGE[0], image_width=IMAGE[1])


def test_onnx_planner_decides_as_the_bf16_torch_planner_in_closed_loop(exported, loop_setup):
    models, scenarios, sensors = loop_setup
    replans = record_closed_loop(PlannerController(EnsemblePredictor(models), PrimitiveBasis.from_allocation()),
                                 scenarios, sensors)
    same, worst, lost = replay(OnnxPlanner(exported), replans)
    assert same.size == 8 * 15  # 8 envs x 15 replans of 0.5 s
    assert 0.1 < lost < 0.5  # the DVL-loss window (2-4 s) is part of the replay
    print(f"bf16: agreement {same.mean():.4f} over {same.size}, max |dJ| {worst.max():.3g}, median {np.median(worst):.3g}")
    assert same.mean() >= MIN_AGREEMENT, (same.mean(), worst)
    assert worst.max() <= BF16_COST_TOLERANCE, worst


def test_onnx_planner_matches_the_float32_torch_planner_to_rounding(exported, loop_setup):
    models, scenarios, sensors = loop_setup
    replans = record_closed_loop(PlannerController(Float32Ensemble(models), PrimitiveBasis.from_allocation()),
                                 scenarios[:4], sensors)
    same, worst, _ = replay(OnnxPlanner(exported), replans)
    print(f"fp32: agreement {same.mean():.4f} over {same.size}, max |dJ| {worst.max():.3g}")
    assert same.all()
    assert worst.max() <= FP32_COST_TOLERANCE, worst
