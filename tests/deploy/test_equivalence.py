"""The exported planner decides as the torch planner: a recorded smoke closed loop, replayed.

The torch planner (``PlannerController``: bf16 autocast encoders, as in every closed-loop run)
drives eight short factorial scenarios with a DVL-loss window; every replan's observation, goal,
DVL flag, chosen candidate and costs are recorded. :class:`OnnxPlanner` (float32) then replays
the same observations in order, carrying its own state. Tolerances (docs/deploy.md):

* decisions: the same candidate (or an identical command sequence: at rest the neutral and
  previous holds coincide) on >= 99 % of replans;
* costs: |J_onnx - J_torch| <= 0.02 against the bf16 planner (the encoders' bf16 rounding of the
  latent), <= 1e-5 against the same planner in float32 (the graphs' own error).

``--quantize int8`` is approximate: >= 97.5 % same decisions against the bf16 planner, |dJ| <=
0.05, and where it chooses differently the torch planner's cost of its choice within 0.05 of its
own (a near-tie). Its calibration store is collected apart from these scenarios (conftest).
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
# --quantize int8 (approximate, docs/deploy.md): seen 118 / 120 same decisions, max |dJ| 0.038, and
# where the choice differs the torch planner rates it within 0.002 of its own (near-ties).
INT8_MIN_AGREEMENT = 0.975
INT8_COST_TOLERANCE = 0.05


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


def replay(planner: OnnxPlanner, replans: list[dict]) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """Agreement per (replan, env), the max |cost difference| per replan, the fraction of DVL-lost
    rows, and the regret per (replan, env): how much more the torch planner's cost of our choice is
    than its own choice's (0 where we agree)."""
    planner.reset(len(replans[0]["goal_body"]))
    same, worst, regret = [], [], []
    for step in replans:
        obs, torch_result = step["obs"], step["result"]
        ours = planner.plan(obs["camera"], obs["sonar"], obs["proprio"], step["goal_body"], step["dvl_valid"],
                            mask=obs["mask"])
        theirs = torch_result.best_index.numpy()
        rows = np.arange(len(theirs))
        identical = np.all(np.abs(ours.commands - torch_result.commands.numpy()) <= 1e-6, axis=(1, 2))
        same.append((ours.best_index == theirs) | identical)
        torch_costs = torch_result.costs.numpy()
        worst.append(float(np.max(np.abs(ours.costs - torch_costs))))
        regret.append(torch_costs[rows, ours.best_index] - torch_costs[rows, theirs])
        assert np.all(ours.costs[rows, ours.best_index] <= ours.costs.min(axis=1))
    lost = float(np.mean([~s["dvl_valid"] for s in replans]))
    return np.concatenate(same), np.asarray(worst), lost, np.concatenate(regret)


@pytest.fixture(scope="module")
def loop_setup(trained_models):
    models = [load_checked_model(trained_models / METHOD / f"seed{s}", METHOD) for s in SEEDS]
    chosen = [s for s in factorial_scenarios(1)][::3][:8]
    scenarios = [replace(s, duration=7.5, dvl_loss_windows=((2.0, 4.0),)) for s in chosen]
    return models, scenarios, SensorConfig(image_height=IMAGE[0], image_width=IMAGE[1])


@pytest.fixture(scope="module")
def bf16_replans(loop_setup) -> list[dict]:
    """The closed loop's torch planner (bf16 autocast encoders), recorded."""
    models, scenarios, sensors = loop_setup
    return record_closed_loop(PlannerController(EnsemblePredictor(models), PrimitiveBasis.from_allocation()),
                              scenarios, sensors)


def test_onnx_planner_decides_as_the_bf16_torch_planner_in_closed_loop(exported, bf16_replans):
    same, worst, lost, _ = replay(OnnxPlanner(exported), bf16_replans)
    assert same.size == 8 * 15  # 8 envs x 15 replans of 0.5 s
    assert 0.1 < lost < 0.5  # the DVL-loss window (2-4 s) is part of the replay
    print(f"bf16: agreement {same.mean():.4f} over {same.size}, max |dJ| {worst.max():.3g}, median {np.median(worst):.3g}")
    assert same.mean() >= MIN_AGREEMENT, (same.mean(), worst)
    assert worst.max() <= BF16_COST_TOLERANCE, worst


def test_int8_planner_decides_as_the_bf16_torch_planner_within_its_tolerance(exported_int8, bf16_replans):
    """``--quantize int8``: the runtime runs the quantized encoders; decisions and costs against the
    closed loop's planner within the int8 tolerances (docs/deploy.md)."""
    import onnx

    planner = OnnxPlanner(exported_int8)
    assert planner.quantization == "int8" and planner.fused_encoders is not None
    manifest = planner.manifest
    assert manifest["quantization"]["mode"] == "int8" and manifest["quantization"]["calibration"]["samples"] > 8
    assert 0 < manifest["quantization"]["max_latent_difference"] <= 0.25
    ops = {n.op_type for n in onnx.load(str(exported_int8 / "encoders.onnx")).graph.node}
    assert {"QuantizeLinear", "DequantizeLinear", "Conv"} <= ops
    same, worst, _, regret = replay(planner, bf16_replans)
    print(f"int8: agreement {same.mean():.4f} over {same.size}, max |dJ| {worst.max():.3g}, median {np.median(worst):.3g}, "
          f"regret where different {np.sort(regret[~same])}")
    assert same.mean() >= INT8_MIN_AGREEMENT, (same.mean(), worst)
    assert worst.max() <= INT8_COST_TOLERANCE, worst
    assert regret.max() <= INT8_COST_TOLERANCE, regret  # a different choice is a near-tie of the torch planner


def test_onnx_planner_matches_the_float32_torch_planner_to_rounding(exported, loop_setup):
    models, scenarios, sensors = loop_setup
    replans = record_closed_loop(PlannerController(Float32Ensemble(models), PrimitiveBasis.from_allocation()),
                                 scenarios[:4], sensors)
    same, worst, _, _ = replay(OnnxPlanner(exported), replans)
    print(f"fp32: agreement {same.mean():.4f} over {same.size}, max |dJ| {worst.max():.3g}")
    assert same.all()
    assert worst.max() <= FP32_COST_TOLERANCE, worst
