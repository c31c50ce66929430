"""The closed-loop rollout: controllers driving lockstep simulator batches (SPEC section 7).

A :class:`Controller` turns observations into thruster commands at every 2 Hz replan: the
K = ``REPLAN_EVERY`` commands that run until the next one (the planner's chosen sequence, or one
command held). :func:`run_episodes` drives one
controller through a batch of scenarios in one :class:`~aquajepa.sim.BatchedUnderwaterEnv`, so
model inference is batched across episodes, and returns each episode's metrics and trajectory.
The two controllers of the benchmark are :class:`PlannerController` (the shared planner around a
predictor: one model, an ensemble or an oracle) and :class:`ReactiveController` (no model).
What the loop guarantees every controller: DVL velocity and altitude are zero wherever the DVL
is invalid (:func:`zero_invalid_dvl`), and the goal comes as a body-frame displacement
(:func:`goal_in_body`); no other privileged odometry reaches a controller.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from aquajepa.control.candidates import PrimitiveBasis
from aquajepa.control.planner import EnsemblePredictor, PlanResult, Predictor, RecedingHorizonPlanner
from aquajepa.control.reactive import reactive_command
from aquajepa.facts import (
    ACTION_DIM,
    CONTROL_DT,
    DVL_PROPRIO_INDICES,
    DVL_VELOCITY,
    HORIZON,
    MASK_FIELDS,
    PROPRIO_DIM,
    REPLAN_EVERY,
    SONAR_PROFILE_BINS,
    SUCCESS_RADIUS,
)
from aquajepa.sim.frames import quaternion_to_matrix

VELOCITY_DIM = 3  # the dv head: body-velocity change (m/s)


# ------------------------------------------------------------------------------ pure helpers
def goal_in_body(goal: np.ndarray, position: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
    """Goal displacement in the body frame (N, 3) m from world goal/position (N, 3) and quaternion (N, 4)."""
    rotation = quaternion_to_matrix(quaternion)
    return np.einsum("nji,nj->ni", rotation, np.asarray(goal) - np.asarray(position))


def zero_invalid_dvl(proprio: np.ndarray, dvl_valid: np.ndarray) -> np.ndarray:
    """Copy of proprio (N, 15) float32 with DVL velocity and altitude zeroed where ``dvl_valid`` (N,) is False.

    The simulator already reports zeros during lost lock; :func:`run_episodes` enforces it before
    every controller call, so that no method can ever see a velocity the DVL did not deliver.
    """
    out = np.array(proprio, dtype=np.float32, copy=True)
    lost = ~np.asarray(dvl_valid, dtype=bool)
    out[np.ix_(lost, np.asarray(DVL_PROPRIO_INDICES))] = 0.0
    return out


def episode_metrics(distance: np.ndarray, clearance: np.ndarray, collision: np.ndarray,
                    commands: np.ndarray, seabed_contact: np.ndarray | None = None) -> dict[str, Any]:
    """Closed-loop outcomes of one episode.

    Args:
        distance: (T,) goal error (m, 3-D) after each of the T steps.
        clearance: (T + 1,) hull-to-obstacle clearance (m) at reset and after each step.
        collision: (T,) bool obstacle contact during each step.
        commands: (T, 8) executed commands.
        seabed_contact: (T,) bool seabed contact during each step (reported, not a failure).

    Returns:
        success (final error <= ``SUCCESS_RADIUS`` and no obstacle contact: a collision ends the episode as a
        failure whatever the distance), final_error, mean_error (over the T post-step samples),
        collision (any obstacle contact), seabed_contact (any), min_clearance, command_tv (sum
        over t >= 1 of |u_t - u_{t-1}|_1).
    """
    distance = np.asarray(distance, dtype=np.float64)
    final = float(distance[-1])
    collided = bool(np.any(collision))
    return {
        "success": bool(final <= SUCCESS_RADIUS and not collided),
        "final_error": final,
        "mean_error": float(distance.mean()),
        "collision": collided,
        "seabed_contact": bool(np.any(seabed_contact)) if seabed_contact is not None else False,
        "min_clearance": float(np.min(clearance)),
        "command_tv": float(np.abs(np.diff(np.asarray(commands, dtype=np.float64), axis=0)).sum()),
    }


def observation_digest(obs: dict[str, np.ndarray], index: int) -> str:
    """SHA-256 of one environment's observation (every array, in key order): the pairing witness."""
    digest = hashlib.sha256()
    for key in sorted(obs):
        digest.update(key.encode())
        digest.update(np.ascontiguousarray(obs[key][index]).tobytes())
    return digest.hexdigest()


# ------------------------------------------------------------------------------ controllers
class Controller(Protocol):
    """What :func:`run_episodes` drives: N environments at once, one call per replan.

    ``needs_images``: whether ``act`` reads camera or sonar; if not, the loop may skip rendering
    them. ``reset(batch)`` forgets everything before a new batch of ``batch`` episodes.
    ``act(obs, goal_body, dvl_valid)`` gets the stacked observations (DVL already zeroed where
    invalid; camera and sonar absent only when ``needs_images`` is False), the goal displacement
    in the body frame (N, 3) m and the DVL lock (N,) bool, and returns the commands in [-1, 1]
    for the K = ``REPLAN_EVERY`` steps until the next replan, (N, K, 8) (or (N, 8), held for the
    K steps), and the chosen candidate index (N,) (-1 if none).
    """

    @property
    def needs_images(self) -> bool: ...

    def reset(self, batch: int) -> None: ...

    def act(self, obs: dict[str, np.ndarray], goal_body: np.ndarray, dvl_valid: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]: ...


def replan_record(result: PlanResult, dvl_velocity: torch.Tensor, dvl_valid: torch.Tensor,
                  goal_body: torch.Tensor) -> dict[str, np.ndarray]:
    """What one replan saw and decided, per environment, for a per-replan trace (N leading).

    ``chosen`` (N,) candidate index; ``v_hat`` (N, 3) m/s its residual-corrected ensemble-mean
    prediction for the next replan (compare with that replan's ``dvl_velocity``); ``dvl_velocity``
    (N, 3) m/s and ``dvl_valid`` (N,) as measured now (zeros while invalid); ``residual`` (N, 3) and
    ``v_star`` (N, 3) m/s; ``goal_body`` (N, 3) m the goal displacement in the body frame and
    ``goal_distance`` (N,) m its norm; ``cost_<term>`` (N,) each weighted term of J
    (``COST_TERMS``) and ``cost_total`` of the chosen candidate; ``hold_index`` / ``hold_cost_total``:
    the cheapest constant candidate (its K commands equal: what runs is what a held command gives).
    """
    assert result.candidates is not None and result.predicted_velocity is not None
    assert result.target_velocity is not None
    rows = torch.arange(result.best_index.shape[0])
    candidates = result.candidates
    constant = (candidates == candidates[:, :, :1]).all(dim=-1).all(dim=-1)  # (N, C); neutral hold always is
    hold_costs = result.costs.masked_fill(~constant, float("inf"))
    hold = hold_costs.argmin(dim=1)
    record = {"chosen": result.best_index, "v_hat": result.predicted_velocity, "dvl_velocity": dvl_velocity,
              "dvl_valid": dvl_valid, "residual": result.residual, "v_star": result.target_velocity,
              "goal_body": goal_body, "goal_distance": torch.linalg.vector_norm(goal_body, dim=-1)}
    record.update({f"cost_{name}": term[rows, result.best_index] for name, term in result.cost_terms.items()})
    record.update(cost_total=result.costs[rows, result.best_index], hold_index=hold,
                  hold_cost_total=result.costs[rows, hold])
    return {name: value.detach().numpy().copy() for name, value in record.items()}


class PlannerController:
    """The shared planner driven by a predictor (one model, an ensemble or an oracle).

    ``trace=True`` keeps :func:`replan_record` of every replan in ``trace_records`` (cleared by
    ``reset``); off by default, when a replan does no extra work.
    """

    def __init__(self, predictor: Predictor, basis: PrimitiveBasis, use_residual: bool = True,
                 execution: str = "sequence", trace: bool = False) -> None:
        self.predictor = predictor
        self.planner = RecedingHorizonPlanner(predictor, basis, use_residual=use_residual, execution=execution)
        self.trace_records: list[dict[str, np.ndarray]] | None = [] if trace else None

    @property
    def needs_images(self) -> bool:
        """Whether any member reads camera or sonar; if not, the loop need not render them."""
        if isinstance(self.predictor, EnsemblePredictor):
            return self.predictor.needs_images
        return self.predictor.image_size is not None

    def reset(self, batch: int) -> None:
        self.planner.reset(batch)
        if self.trace_records is not None:
            self.trace_records = []

    def act(self, obs: dict[str, np.ndarray], goal_body: np.ndarray, dvl_valid: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
        """(N, K, 8) commands for the next K steps and (N,) chosen candidate index at a replan.

        ``obs`` may lack camera and sonar only when no member reads them (``needs_images``
        False); blank images of the model size are passed instead.
        """
        proprio = np.asarray(obs["proprio"], dtype=np.float32)
        inputs = {"proprio": torch.from_numpy(proprio), "mask": torch.from_numpy(np.asarray(obs["mask"], np.float32))}
        if self.predictor.image_size is not None:
            from aquajepa.data.windows import observation_to_tensors

            h, w = self.predictor.image_size
            if "camera" in obs and "sonar" in obs:
                inputs = observation_to_tensors({**obs, "proprio": proprio}, (h, w))
            elif self.needs_images:
                raise ValueError("the planner's models read camera/sonar but the observation has none")
            else:
                n = proprio.shape[0]
                inputs.update(camera=torch.zeros(n, 3, h, w), sonar=torch.zeros(n, 1, h, w))
        inputs["dvl_valid"] = torch.from_numpy(np.asarray(dvl_valid, dtype=np.float32))
        velocity = torch.from_numpy(proprio[:, DVL_VELOCITY])
        valid = torch.from_numpy(np.asarray(dvl_valid, dtype=bool))
        goal = torch.from_numpy(goal_body.astype(np.float32))
        result = self.planner.plan(inputs, velocity, valid, goal)
        if self.trace_records is not None:
            self.trace_records.append(replan_record(result, velocity, valid, goal))
        return result.commands.numpy().astype(np.float64), result.best_index.numpy()


class ReactiveController:
    """The model-free goal-seeking law of :mod:`aquajepa.control.reactive` (reads the raw sonar)."""

    needs_images = True  # it reads the raw sonar (the simulator renders camera and sonar together)

    def __init__(self, basis: PrimitiveBasis) -> None:
        self.basis = basis

    def reset(self, batch: int) -> None:
        del batch

    def act(self, obs: dict[str, np.ndarray], goal_body: np.ndarray, dvl_valid: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
        proprio = np.asarray(obs["proprio"], dtype=np.float32)
        command = reactive_command(self.basis, torch.from_numpy(goal_body.astype(np.float32)),
                                   torch.from_numpy(proprio[:, DVL_VELOCITY]),
                                   torch.from_numpy(np.asarray(dvl_valid, dtype=bool)), obs["sonar"])
        return command.numpy().astype(np.float64), np.full(len(goal_body), -1)


def load_checked_model(checkpoint: Path, method: str):
    """Load a world model and check it is ``method``, was trained with the candidate library's horizon
    ``HORIZON`` and predicts the planner's heads ``dv`` (3) and ``sonar_profile`` (``SONAR_PROFILE_BINS``)
    for candidates (B, C, ``HORIZON``, 8).

    Raises ValueError naming the checkpoint otherwise.
    """
    from aquajepa.train.checkpoint import load_world_model

    try:
        model = load_world_model(checkpoint)
    except (ValueError, OSError) as error:
        raise ValueError(f"checkpoint {checkpoint} cannot drive the planner: {error}") from None
    if model.method != method:
        raise ValueError(f"checkpoint {checkpoint} holds method {model.method!r}, expected {method!r}")
    if model.horizon != HORIZON:
        raise ValueError(f"checkpoint {checkpoint} was trained with horizon {model.horizon}, but the planner's "
                         f"candidate library has horizon {HORIZON}")
    h, w = model.image_size
    candidates = 2
    probe = {"camera": torch.zeros(1, 3, h, w), "sonar": torch.zeros(1, 1, h, w),
             "proprio": torch.zeros(1, PROPRIO_DIM), "mask": torch.ones(1, len(MASK_FIELDS))}
    out = model.predict_candidates(probe, torch.zeros(1, candidates, HORIZON, ACTION_DIM),
                                   torch.full((1, 1), HORIZON * CONTROL_DT))
    expected = {"dv": (1, candidates, VELOCITY_DIM), "sonar_profile": (1, candidates, SONAR_PROFILE_BINS)}
    for key, shape in expected.items():
        if key not in out or tuple(out[key].shape) != shape:
            got = tuple(out[key].shape) if key in out else "missing"
            raise ValueError(f"checkpoint {checkpoint} ({method}) lacks the planner head {key!r} "
                             f"with shape {shape} (got {got})")
    return model


# ------------------------------------------------------------------------------ the lockstep loop
def executable_plan(commands: np.ndarray, n: int) -> np.ndarray:
    """A controller's answer at a replan as the (N, REPLAN_EVERY, 8) commands of the next 0.5 s.

    (N, 8) is held for the interval; (N, K, 8) must have K = REPLAN_EVERY (the planner's horizon
    spans exactly one replan interval). ValueError otherwise.
    """
    commands = np.asarray(commands, dtype=np.float64)
    if commands.shape == (n, ACTION_DIM):
        return np.repeat(commands[:, None, :], REPLAN_EVERY, axis=1)
    if commands.shape != (n, REPLAN_EVERY, ACTION_DIM):
        raise ValueError(f"a controller must return ({n}, {ACTION_DIM}) or ({n}, {REPLAN_EVERY}, {ACTION_DIM}) "
                         f"commands, got {commands.shape}")
    return commands


@dataclass
class EpisodeResult:
    """Metrics and trajectory of one finished episode."""

    scenario: Any
    metrics: dict[str, Any]
    trajectory: dict[str, np.ndarray] = field(repr=False)


def run_episodes(controller: Controller, scenarios: Sequence, sensors, on_step: Callable[[], None] | None = None,
                 env_factory: Callable[[list, Any], Any] | None = None,
                 skip_unused_images: bool = False) -> list[EpisodeResult]:
    """Drive ``controller`` through ``scenarios`` (equal durations) in one lockstep batch.

    Replans every ``REPLAN_EVERY`` steps (2 Hz) on full observations and runs the K commands the
    controller returned (:func:`executable_plan`) until the next replan; camera and sonar are not
    rendered in between. With ``skip_unused_images`` (the study
    runner), a controller whose ``needs_images`` is False (the state-only ensemble) never has them
    rendered after the reset (whose observation is the pairing witness); its episodes are
    unchanged, since no member reads them. ``wall_time`` is the batch's wall time divided by N.
    ``env_factory(scenarios, sensors)`` replaces ``BatchedUnderwaterEnv`` (oracles, instrumentation).

    Trajectory arrays per episode (T steps): ``position`` (T+1, 3), ``quaternion`` (T+1, 4),
    ``clearance`` (T+1,), ``dvl_valid`` (T+1,), ``time`` (T+1,), ``distance`` (T,), ``collision``
    (T,), ``commands`` (T, 8), ``chosen_candidate`` (replans,), ``replan_steps``, ``goal`` (3,),
    ``initial_observation_digest`` and ``scenario_json``.
    """
    from aquajepa.sim import BatchedUnderwaterEnv

    durations = {float(s.duration) for s in scenarios}
    if len(durations) != 1:
        raise ValueError(f"scenarios of one batch must share a duration, got {sorted(durations)}")
    steps = int(round(durations.pop() / CONTROL_DT))
    n = len(scenarios)
    render_images = not skip_unused_images or controller.needs_images
    start = time.perf_counter()
    env = (env_factory or BatchedUnderwaterEnv)(list(scenarios), sensors)
    try:
        obs, info = env.reset()
        digests = [observation_digest(obs, i) for i in range(n)]
        controller.reset(n)
        position = [np.asarray(info["position"], np.float64)]
        quaternion = [np.asarray(info["quaternion"], np.float64)]
        clearance = [np.asarray(info["min_clearance"], np.float64)]
        dvl_valid = [np.asarray(info["dvl_valid"], bool)]
        times = [np.asarray(info["time"], np.float64)]
        distance, collision, seabed, commands_log, replans, chosen = [], [], [], [], [], []
        done = np.zeros(n, dtype=bool)
        plan = np.zeros((n, REPLAN_EVERY, ACTION_DIM))
        for t in range(steps):
            if t % REPLAN_EVERY == 0:
                valid = np.asarray(info["dvl_valid"], bool)
                goal_body = goal_in_body(info["goal"], info["position"], info["quaternion"])
                seen = {**obs, "proprio": zero_invalid_dvl(obs["proprio"], valid)}
                plan, best = controller.act(seen, goal_body, valid)
                plan = np.where(done[:, None, None], 0.0, executable_plan(plan, n))  # finished episodes idle
                replans.append(t)
                chosen.append(best)
            commands = np.where(done[:, None], 0.0, plan[:, t % REPLAN_EVERY])  # ended episodes idle
            observe = render_images and (t + 1) % REPLAN_EVERY == 0 and t + 1 < steps
            obs, _, terminated, truncated, info = env.step(commands, observe=observe)
            commands_log.append(commands.copy())
            position.append(np.asarray(info["position"], np.float64))
            quaternion.append(np.asarray(info["quaternion"], np.float64))
            clearance.append(np.asarray(info["min_clearance"], np.float64))
            dvl_valid.append(np.asarray(info["dvl_valid"], bool))
            times.append(np.asarray(info["time"], np.float64))
            distance.append(np.asarray(info["distance_to_goal"], np.float64))
            # The collision rule (docs/benchmark-calibration.md): an obstacle contact terminates
            # the episode (a failure); the vehicle then idles (zero commands) to the end of the
            # lockstep batch. Seabed contact is logged apart and ends nothing.
            obstacle = np.asarray(info["obstacle_contact"], bool)
            collision.append(obstacle)
            seabed.append(np.asarray(info["seabed_contact"], bool))
            done |= np.asarray(terminated, bool) | np.asarray(truncated, bool) | obstacle
            if on_step is not None:
                on_step()
        goal = np.asarray(info["goal"], np.float64)
    finally:
        close = getattr(env, "close", None)
        if close is not None:
            close()
    wall = (time.perf_counter() - start) / n
    stacked = {name: np.stack(values, axis=1) for name, values in (
        ("position", position), ("quaternion", quaternion), ("clearance", clearance),
        ("dvl_valid", dvl_valid), ("time", times), ("distance", distance), ("collision", collision), ("seabed_contact", seabed),
        ("commands", commands_log), ("chosen_candidate", chosen))}
    results = []
    for i, scenario in enumerate(scenarios):
        trajectory = {name: values[i] for name, values in stacked.items()}
        trajectory.update(goal=goal[i], replan_steps=np.asarray(replans), initial_observation_digest=np.asarray(digests[i]),
                          scenario_json=np.asarray(json.dumps(scenario.to_dict())))
        metrics = episode_metrics(trajectory["distance"], trajectory["clearance"], trajectory["collision"],
                                  trajectory["commands"], trajectory["seabed_contact"])
        metrics["wall_time"] = wall
        results.append(EpisodeResult(scenario, metrics, trajectory))
    return results
