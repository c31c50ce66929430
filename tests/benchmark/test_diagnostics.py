"""Diagnostic controllers: the blind floor's command law, the oracle's exact rollouts, oracle vs blind,
and the pairing of worlds across controllers."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from aquajepa.benchmark.diagnostics import (
    BlindController,
    OracleController,
    OraclePredictor,
    oracle_env_factory,
)
from aquajepa.control.candidates import PrimitiveBasis, build_candidates
from aquajepa.control.rollout import PlannerController, ReactiveController, run_episodes
from aquajepa.data.windows import sonar_profile
from aquajepa.sim import BatchedUnderwaterEnv, Scenario, SensorConfig, UnderwaterEnv, factorial_scenarios

SENSORS = SensorConfig(image_height=32, image_width=40)
# A coarser sonar fan keeps the oracle (one sonar render per candidate) quick in closed loop.
COARSE_SONAR = SensorConfig(image_height=32, image_width=40, sonar_beams=24, sonar_bins=64, sonar_elevation_rays=8)


@pytest.fixture(scope="module")
def basis():
    return PrimitiveBasis.from_allocation()


def _scenario(scenario_id: str, replicates: int = 1) -> Scenario:
    return next(s for s in factorial_scenarios(replicates) if s.scenario_id == scenario_id)


def test_blind_command_by_hand(basis):
    surge, sway, heave, yaw = (basis.patterns[i].double().numpy() for i in (0, 1, 2, 5))
    goals = np.array([[6.0, 2.0, -0.5],   # far, ahead-left and slightly below: capped v*, a left turn
                      [0.2, -0.1, 0.05],  # within 1 m horizontally: v* = d, no turn
                      [5.0, 5.0, 0.0]])   # 45 deg: the sum exceeds the 0.45 clip on some thrusters
    controller = BlindController(basis)
    # It reads no sensor: observations and DVL flags are ignored.
    commands, index = controller.act({}, goals, np.array([True, False, True]))
    assert commands.shape == (3, 8) and list(index) == [-1, -1, -1]
    for goal, command in zip(goals, commands, strict=True):
        distance = np.linalg.norm(goal)
        v_star = goal * min(1.0, 0.40 / distance)
        bearing = math.atan2(goal[1], goal[0])
        turn = 0.15 * np.clip(bearing / (math.pi / 2), -1, 1) if np.hypot(goal[0], goal[1]) >= 1.0 else 0.0
        expected = 0.75 * (v_star[0] * surge + v_star[1] * sway + v_star[2] * heave) + turn * yaw
        np.testing.assert_allclose(command, np.clip(expected, -0.45, 0.45), atol=1e-6)
    assert np.isclose(np.abs(commands[2]).max(), 0.45)  # the clip is reached
    assert not BlindController.needs_images


def _body_velocity(env: UnderwaterEnv) -> np.ndarray:
    return env.data.xmat[env.body].reshape(3, 3).T @ env.data.qvel[:3]


def test_oracle_rollout_equals_an_independent_copy_and_step(basis):
    # Shifted regime (0.18 m/s current, 0.82-0.88 efficiencies) near a pillar, so that dynamics,
    # current and sonar all matter.
    scenario = _scenario("open_arc/j0.10/shifted/r0").with_changes(initial_pose=(3.8, 0.4, -2.0, 0.2), duration=5.0)
    warmup = np.random.default_rng(0).uniform(-0.3, 0.3, size=(7, 8))
    live = BatchedUnderwaterEnv([scenario], SENSORS)
    twin = UnderwaterEnv(scenario, SENSORS)
    live.reset(observe=False)
    twin.reset(observe=False)
    for command in warmup:
        live.step(command[None], observe=False)
        twin.step(command, observe=False)
    oracle = OraclePredictor(live)
    state_before = live.envs[0].data.qpos.copy(), live.envs[0].data.qvel.copy(), live.envs[0].step_index
    goal_body = torch.tensor([[7.0, -0.4, 0.0]])
    candidates = build_candidates(basis, goal_body, torch.as_tensor(warmup[-1:], dtype=torch.float32),
                                  torch.zeros(1, 3))
    out = oracle({}, candidates, torch.full((1, 1), 0.5))
    assert out["dv"].shape == (1, 1, candidates.shape[1], 3) and out["sonar_profile"].shape == (1, 1, candidates.shape[1], 32)
    # The live world did not move.
    np.testing.assert_array_equal(live.envs[0].data.qpos, state_before[0])
    np.testing.assert_array_equal(live.envs[0].data.qvel, state_before[1])
    assert live.envs[0].step_index == state_before[2]
    # Independently: a second env in the same state executes candidates through its public step.
    for c in (0, 7, 41, 58):  # neutral, a surge primitive, a goal pulse, a goal-and-turn ramp
        sequence = candidates[0, c].double().numpy()
        dv, profile = oracle.rollout_with_sonar(0, sequence)
        check = copy.deepcopy(twin)
        start = _body_velocity(check)
        for k, command in enumerate(sequence):
            obs, *_ = check.step(command, observe=k == len(sequence) - 1)
        np.testing.assert_allclose(dv, _body_velocity(check) - start, rtol=0, atol=1e-12)
        np.testing.assert_allclose(profile, sonar_profile(obs["sonar"]), rtol=0, atol=1e-7)
        np.testing.assert_allclose(out["dv"][0, 0, c].numpy(), dv, atol=1e-6)
        np.testing.assert_allclose(out["sonar_profile"][0, 0, c].numpy(), profile, atol=1e-7)
    # Every candidate of the batched call (prefix tree, worlds stepped together, one sonar stack)
    # equals the plain one-candidate path bit for bit (as float32): the ramps, pulses and holds of
    # the library share prefixes, and a repeated candidate is rolled out once.
    sequences = candidates[0].double().numpy()
    assert len({s[:2].tobytes() for s in sequences}) < len({s.tobytes() for s in sequences})
    for c, sequence in enumerate(sequences):
        dv, profile = oracle.rollout_with_sonar(0, sequence)
        assert out["dv"][0, 0, c].numpy().tobytes() == dv.astype(np.float32).tobytes(), c
        assert out["sonar_profile"][0, 0, c].numpy().tobytes() == profile.astype(np.float32).tobytes(), c
    repeated = candidates.clone()
    repeated[0, 5] = repeated[0, 7]
    again = oracle({}, repeated, torch.full((1, 1), 0.5))
    assert torch.equal(again["dv"][0, 0, 5], out["dv"][0, 0, 7])
    keep = [c for c in range(candidates.shape[1]) if c != 5]
    assert torch.equal(again["dv"][..., keep, :], out["dv"][..., keep, :])
    assert torch.equal(again["sonar_profile"][..., keep, :], out["sonar_profile"][..., keep, :])
    assert out["sonar_profile"][0, 0, :, :11].mean() > 0.02  # the pillar is in the near range
    assert out["dv"][0, 0].abs().amax() > 0.05  # the candidates really differ
    with pytest.raises(ValueError, match="bound to 1"):
        oracle({}, candidates.expand(2, -1, -1, -1), torch.full((2, 1), 0.5))
    live.close()
    twin.close()


def test_oracle_beats_blind_on_a_small_layout(basis):
    # 20 s each: the east corridor (its factorial world, nominal regime) and station keeping in open
    # water against the shifted regime's 0.18 m/s current, 3 m short of the goal. On the T200
    # vehicle (BLUEROV2_HEAVY_T200): with the paper's slower Stonefish-thruster vehicle the shared
    # planner's 0.5 s horizon does not beat blind here (docs/benchmark-calibration.md, findings).
    from aquajepa.sim.vehicle import BLUEROV2_HEAVY_T200

    shifted = _scenario("open_arc/j0.10/shifted/r0")
    scenarios = [
        _scenario("east_corridor/j0.10/nominal/r0").with_changes(duration=20.0),
        Scenario(layout="open_water", current_speed=0.18, current_heading=2.0,
                 thruster_efficiency=shifted.thruster_efficiency, initial_pose=(7.0, 0.0, -2.0, 0.0),
                 seed=5, duration=20.0, scenario_id="open_water/station"),
    ]
    blind = run_episodes(BlindController(basis), scenarios, COARSE_SONAR,
                         env_factory=lambda s, c: BatchedUnderwaterEnv(list(s), c, BLUEROV2_HEAVY_T200))
    oracle = OracleController(basis, params=BLUEROV2_HEAVY_T200)
    assert oracle.env_factory(scenarios[:1], COARSE_SONAR).envs[0].params.thruster_model == "t200"
    assert isinstance(oracle, PlannerController) and not oracle.needs_images
    perfect = run_episodes(oracle, scenarios, COARSE_SONAR, env_factory=oracle.env_factory)
    for b, o in zip(blind, perfect, strict=True):
        assert o.metrics["final_error"] < b.metrics["final_error"], o.scenario.scenario_id
        assert not o.metrics["collision"], o.scenario.scenario_id
    assert perfect[1].metrics["final_error"] < 0.5 * blind[1].metrics["final_error"]  # it holds station


def test_oracle_controller_refuses_an_unknown_execution_option(basis):
    with pytest.raises(ValueError, match="execution"):
        OracleController(basis, execution="last")
    # With no option the planner default is kept; the factory binds the oracle to the env it builds.
    controller = OracleController(basis)
    env = controller.env_factory([_scenario("open_arc/j0.10/nominal/r0")], SENSORS)
    assert controller.oracle.envs == env.envs
    env.close()
    lone = OraclePredictor()
    env = oracle_env_factory(lone)([_scenario("open_arc/j0.10/nominal/r0")], SENSORS)
    assert lone.envs == env.envs
    env.close()


def test_controllers_see_identical_worlds_and_scenarios_differ(basis):
    # Two cells of one layout and replicate (the old design gave them one world and identical reset
    # observations) and two replicates of one cell.
    ids = ["north_slalom/j0.15/nominal/r0", "north_slalom/j0.15/shifted/r0", "north_slalom/j0.15/nominal/r1"]
    scenarios = [_scenario(i, replicates=2).with_changes(duration=0.5) for i in ids]
    runs = {name: run_episodes(controller, scenarios, SENSORS)
            for name, controller in (("blind", BlindController(basis)), ("reactive", ReactiveController(basis)))}
    for i, scenario in enumerate(scenarios):
        digests = {str(runs[name][i].trajectory["initial_observation_digest"]) for name in runs}
        assert len(digests) == 1, scenario.scenario_id  # every controller meets the same world
        starts = [runs[name][i].trajectory["position"][0] for name in runs]
        np.testing.assert_array_equal(starts[0], starts[1])
        np.testing.assert_allclose(starts[0], scenario.initial_pose[:3])
    across = {str(r.trajectory["initial_observation_digest"]) for r in runs["blind"]}
    assert len(across) == 3  # distinct worlds: lighting, jitter, pose and noise differ per scenario
    assert len({r.scenario.current_heading for r in runs["blind"]}) == 3
