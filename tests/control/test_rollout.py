"""The closed-loop rollout: oracle planning, 2 Hz hold, DVL-loss handling, reactive law, metrics."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from aquajepa.control.candidates import PrimitiveBasis, build_candidates, candidate_names
from aquajepa.control.planner import desired_velocity
from aquajepa.control.rollout import (
    PlannerController,
    ReactiveController,
    episode_metrics,
    goal_in_body,
    run_episodes,
    zero_invalid_dvl,
)
from aquajepa.facts import REPLAN_EVERY
from aquajepa.sim import BatchedUnderwaterEnv, SensorConfig
from aquajepa.sim.frames import quaternion_to_matrix
from aquajepa.sim.vehicle import BLUEROV2_HEAVY, BLUEROV2_HEAVY_T200, allocation_matrix

SENSORS = SensorConfig(image_height=32, image_width=40)


@pytest.fixture(scope="module")
def basis():
    return PrimitiveBasis.from_allocation()


class RecordingEnv(BatchedUnderwaterEnv):
    """Records the ``observe`` flag of every step."""

    def __init__(self, scenarios, sensors):
        super().__init__(scenarios, sensors)
        self.observed: list[bool] = []

    def step(self, actions, observe=True):
        self.observed.append(observe)
        return super().step(actions, observe=observe)


def oracle_factory(oracle_class, holder: dict, params=BLUEROV2_HEAVY):
    def make(scenarios, sensors):
        env = BatchedUnderwaterEnv(scenarios, sensors, params)
        holder["oracle"].__init__(env)
        return env
    return make


def test_oracle_planner_picks_the_oracles_best_and_reaches_the_goal(basis, open_water_scenario, oracle_class):
    env = BatchedUnderwaterEnv([open_water_scenario], SENSORS)
    obs, info = env.reset()
    oracle = oracle_class(env)
    controller = PlannerController(oracle, basis, use_residual=False)
    controller.reset(1)
    goal_body = goal_in_body(info["goal"], info["position"], info["quaternion"])
    command, best = controller.act(obs, goal_body, info["dvl_valid"])
    # Independent brute force: roll out each candidate, J with the hand-written formula (sonar 0, M = 1).
    candidates = build_candidates(basis, torch.as_tensor(goal_body, dtype=torch.float32), torch.zeros(1, 8),
                                  torch.as_tensor(obs["proprio"][:, :3])).double().numpy()[0]
    v_now = obs["proprio"][0, :3].astype(np.float64)
    target = desired_velocity(torch.as_tensor(goal_body)).numpy()[0]
    costs = [np.abs(v_now + oracle.rollout(0, seq) - target).sum() + 0.001 * np.abs(seq).sum()
             + 0.005 * np.abs(seq[0]).sum() for seq in candidates]
    assert int(best[0]) == int(np.argmin(costs))
    assert np.allclose(command[0], candidates[int(np.argmin(costs))], atol=1e-6)  # the whole sequence
    assert candidate_names()[int(best[0])].startswith(("goal_", "surge+"))  # goal is straight ahead
    env.close()

    holder = {"oracle": oracle_class.__new__(oracle_class)}
    controller = PlannerController(holder["oracle"], basis, use_residual=False)
    (result,) = run_episodes(controller, [open_water_scenario], SENSORS,
                             env_factory=oracle_factory(oracle_class, holder))
    assert result.metrics["success"]
    assert result.metrics["final_error"] < 0.5
    assert not result.metrics["collision"]


class LinearPredictor:
    """dv = 0.02 x commanded force of the first command; flat sonar; proprio-only (no images)."""

    image_size = None

    def __init__(self):
        self.alloc = torch.as_tensor(allocation_matrix(), dtype=torch.float32)
        self.inputs: list[dict] = []
        self.candidates: list[torch.Tensor] = []

    def __call__(self, inputs, candidates, dt):
        self.inputs.append({k: v.clone() for k, v in inputs.items()})
        self.candidates.append(candidates.clone())
        dv = 0.02 * candidates[:, :, 0, :] @ self.alloc[:3].T
        return {"dv": dv[None], "sonar_profile": torch.zeros(1, *candidates.shape[:2], 32)}


class StateRecordingController(PlannerController):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.residuals: list[torch.Tensor] = []

    def act(self, obs, goal_body, dvl_valid):
        out = super().act(obs, goal_body, dvl_valid)
        self.residuals.append(self.planner.state.residual.clone())
        return out


def test_chosen_sequence_runs_between_updates_and_observation_only_at_replans(basis, open_water_scenario):
    envs = []

    def make(scenarios, sensors):
        envs.append(RecordingEnv(scenarios, sensors))
        return envs[-1]

    controller = PlannerController(LinearPredictor(), basis)
    (result,) = run_episodes(controller, [open_water_scenario], SENSORS, env_factory=make)
    commands = result.trajectory["commands"]
    steps = len(commands)
    assert steps == round(open_water_scenario.duration / 0.1)
    assert list(result.trajectory["replan_steps"]) == list(range(0, steps, REPLAN_EVERY))
    blocks = commands.reshape(-1, REPLAN_EVERY, 8)
    chosen = result.trajectory["chosen_candidate"]
    assert np.abs(np.diff(blocks[:, 0], axis=0)).sum() > 0  # it does replan
    # Each 0.5 s block is exactly the chosen candidate's K = 5 commands (ramps and pulses too).
    library = controller.predictor.candidates
    for block, index, candidates in zip(blocks, chosen, library, strict=True):
        assert np.allclose(block, candidates[0, index].numpy(), atol=1e-7)
    observed = envs[0].observed
    assert observed == [(t + 1) % REPLAN_EVERY == 0 and t + 1 < steps for t in range(steps)]


def test_dvl_loss_zeroes_inputs_and_pauses_the_residual(basis, open_water_scenario):
    predictor = LinearPredictor()
    controller = StateRecordingController(predictor, basis)
    (result,) = run_episodes(controller, [open_water_scenario], SENSORS)
    replan_times = result.trajectory["time"][result.trajectory["replan_steps"]]
    lost = (replan_times >= 5.0) & (replan_times < 8.0)
    assert lost.sum() == 6
    valid_flags = result.trajectory["dvl_valid"][result.trajectory["replan_steps"]]
    assert np.array_equal(valid_flags, ~lost)
    for inputs, is_lost in zip(predictor.inputs, lost, strict=True):
        velocity, altitude = inputs["proprio"][0, :3], inputs["proprio"][0, 14]
        if is_lost:
            assert torch.equal(velocity, torch.zeros(3)) and altitude.item() == 0.0
            assert inputs["dvl_valid"].item() == 0.0
        else:
            assert altitude.item() > 1.0 and inputs["dvl_valid"].item() == 1.0
    residuals = torch.stack(controller.residuals)[:, 0]
    lost_index = np.flatnonzero(lost)
    # Frozen from the last valid replan through the loss window and the first replan after it.
    frozen = residuals[lost_index[0] - 1]
    for i in [*lost_index, lost_index[-1] + 1]:
        assert torch.equal(residuals[i], frozen)
    assert residuals[: lost_index[0]].abs().sum() > 0  # it adapts while valid
    assert not torch.equal(residuals[lost_index[-1] + 2], frozen)


def test_zero_invalid_dvl_enforces_zeros():
    proprio = np.arange(30, dtype=np.float32).reshape(2, 15) + 1
    out = zero_invalid_dvl(proprio, np.array([True, False]))
    assert np.array_equal(out[0], proprio[0])
    assert np.array_equal(out[1, :3], np.zeros(3)) and out[1, 14] == 0.0
    assert np.array_equal(out[1, 3:14], proprio[1, 3:14])
    assert proprio[1, 0] == 16.0  # input untouched


def test_reactive_reaches_open_water_goal_with_documented_clearance(basis, open_water_scenario):
    (result,) = run_episodes(ReactiveController(basis), [open_water_scenario], SENSORS)
    m = result.metrics
    assert m["success"] and m["final_error"] < 0.5
    assert not m["collision"]
    assert m["min_clearance"] >= 1.5  # docs/planner.md: the open-water path keeps >= 1.5 m
    assert np.abs(result.trajectory["commands"]).max() <= 0.45 + 1e-9


def test_goal_in_body_rotates_world_displacement():
    yaw = np.pi / 2  # body x points north
    quat = np.array([[np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]])
    body = goal_in_body(np.array([[1.0, 5.0, -1.0]]), np.array([[1.0, 1.0, -2.0]]), quat)
    assert np.allclose(body, [[4.0, 0.0, 1.0]])
    assert np.allclose(quaternion_to_matrix(np.array([1.0, 0, 0, 0])), np.eye(3))


def test_episode_metrics_by_hand():
    distance = np.array([3.0, 2.0, 0.9])
    clearance = np.array([2.0, 1.5, 0.7, 1.0])
    commands = np.zeros((3, 8))
    commands[1, 0], commands[2, 0], commands[2, 1] = 0.3, 0.1, -0.2
    m = episode_metrics(distance, clearance, np.array([False, True, False]), commands)
    # An obstacle contact fails the episode whatever the final distance (the collision rule).
    assert m == {"success": False, "final_error": 0.9, "mean_error": pytest.approx(5.9 / 3), "collision": True,
                 "seabed_contact": False, "min_clearance": 0.7, "command_tv": pytest.approx(0.3 + 0.2 + 0.2)}
    # Seabed contact is reported apart and is no failure by itself.
    m = episode_metrics(distance, clearance, np.zeros(3, bool), commands, seabed_contact=np.array([True, False, False]))
    assert m["success"] and m["seabed_contact"] and not m["collision"]
    assert not episode_metrics(np.array([1.01]), np.array([1.0]), np.array([False]), commands[:1])["success"]


def test_a_model_trained_for_another_horizon_is_recorded_and_refused_by_the_planner(basis, tmp_path):
    from aquajepa.control.planner import EnsemblePredictor, RecedingHorizonPlanner
    from aquajepa.control.rollout import load_checked_model
    from aquajepa.facts import HORIZON
    from aquajepa.train.checkpoint import load_world_model, read_config
    from aquajepa.train.config import TrainConfig
    from aquajepa.train.synthetic import SyntheticWindowDataset
    from aquajepa.train.trainer import train_method

    assert HORIZON == 5
    windows = {k: SyntheticWindowDataset(24, (16, 24), seed=s, horizon=3) for k, s in (("train", 0), ("val", 1))}
    out = train_method("state_only", 11, windows["train"], windows["val"], tmp_path / "k3",
                       TrainConfig(epochs=1, batch_size=8), progress=False)
    assert read_config(out)["horizon"] == 3
    model = load_world_model(out)
    assert model.horizon == 3
    with pytest.raises(ValueError) as info:
        load_checked_model(out, "state_only")
    message = str(info.value)
    assert message == (f"checkpoint {out} was trained with horizon 3, but the planner's candidate library "
                       f"has horizon {HORIZON}")
    with pytest.raises(ValueError, match="trained with horizon 3, but the planner's candidate library has horizon 5"):
        RecedingHorizonPlanner(EnsemblePredictor([model]), basis)


RAMPS = [i for i, name in enumerate(candidate_names()) if "_ramp_" in name]


def ramp_lover(oracle_class):
    """Exact simulator rollouts, except that every ramp's velocity change is overrated 1.6x: the
    ranking error the AquaJEPA-robust planner made on east_corridor (issue 14)."""

    class RampLover(oracle_class):
        def __call__(self, inputs, candidates, dt):
            out = super().__call__(inputs, candidates, dt)
            out["dv"][:, :, RAMPS] *= 1.6
            return out

    return RampLover


@pytest.mark.parametrize("execution", ["first", "sequence"])
def test_a_model_that_overrates_ramps_traps_only_a_planner_that_runs_the_first_command(
        basis, open_water_scenario, oracle_class, execution, monkeypatch):
    # On the T200 vehicle and the paper's amplitudes, where issue 14 measured the trap (a 1.6x ramp
    # overrating): the paper's slower Stonefish-thruster vehicle changes its velocity less within
    # 0.5 s, and the stretched library's constants reach v* on their own, so 1.6x no longer lifts
    # the ramps above them. The test is about the planner's execution.
    from aquajepa.control import candidates

    monkeypatch.setattr(candidates, "AMPLITUDES", tuple(candidates.NOMINAL_AMPLITUDE * s
                                                        for s in candidates.AMPLITUDE_SCALES))
    lover = ramp_lover(oracle_class)
    holder = {"oracle": lover.__new__(lover)}
    controller = StateRecordingController(holder["oracle"], basis, execution=execution)
    (result,) = run_episodes(controller, [open_water_scenario.with_changes(duration=16.0)], SENSORS,
                             env_factory=oracle_factory(lover, holder, BLUEROV2_HEAVY_T200))
    chosen = result.trajectory["chosen_candidate"]
    surge_residual = torch.stack(controller.residuals)[:, 0, 0]
    if execution == "first":
        # The ramp wins every replan, but only its first command (a fifth of its peak) runs: the
        # vehicle crawls, and the residual absorbs the scored-vs-executed gap at its -0.20 m/s clip
        # (lowering every prediction alike) instead of exposing the ranking error.
        assert np.isin(chosen[:10], RAMPS).all()  # until the DVL-loss window at 5 s
        assert surge_residual.min().item() <= -0.19
        assert result.metrics["mean_error"] > 2.5
    else:
        # The ramp runs as scored, its overrated outcome shows at the next replan, and the
        # planner moves on to constant commands; the residual stays small.
        assert np.isin(chosen[1:20], RAMPS).mean() < 0.3
        assert surge_residual.abs().max().item() < 0.05
        assert result.metrics["mean_error"] < 2.0
        assert result.metrics["success"] and result.metrics["final_error"] < 0.5


class _ConstantController:
    """Holds one command at every replan (no sensing): drives the vehicle into what is ahead."""

    needs_images = False

    def __init__(self, command: np.ndarray) -> None:
        self.command = command

    def reset(self, batch: int) -> None:
        del batch

    def act(self, obs, goal_body, dvl_valid):
        return np.repeat(self.command[None], len(goal_body), axis=0), np.full(len(goal_body), -1)


def test_an_obstacle_collision_ends_the_episode_as_a_failure(basis):
    from aquajepa.sim import Scenario
    from aquajepa.sim.scene import build_layout
    from aquajepa.sim.vehicle import BLUEROV2_HEAVY, wrench_to_command

    # 0.4 m (hull to surface) west of the open arc's first pillar, facing it, pushing at 0.6;
    # an open-water twin (no pillar) shows the same push would otherwise keep going.
    base = Scenario(layout="open_arc", seed=3, duration=4.0)
    pillar = build_layout("open_arc", base.seed).obstacles[0]
    start = (pillar.x - pillar.size[0] - BLUEROV2_HEAVY.hull_half_size[0] - 0.4, pillar.y, -2.0, 0.0)
    rammed = base.with_changes(initial_pose=start)
    free = Scenario(layout="open_water", initial_pose=start, duration=4.0, seed=3)
    surge = 0.6 * wrench_to_command(np.array([1.0, 0, 0, 0, 0, 0]))
    hit, missed = run_episodes(_ConstantController(surge), [rammed, free], SENSORS)
    contact = hit.trajectory["collision"]
    first = int(np.argmax(contact))
    assert contact.any() and hit.metrics["collision"] and not hit.metrics["success"]
    assert not hit.metrics["seabed_contact"]
    # Terminated at the first contact: every later command is zero (the vehicle idles).
    assert np.all(hit.trajectory["commands"][first + 1:] == 0.0)
    assert np.all(hit.trajectory["commands"][: first + 1] == surge)
    assert first + 1 < len(contact)
    assert not missed.metrics["collision"] and np.all(missed.trajectory["commands"] == surge)
