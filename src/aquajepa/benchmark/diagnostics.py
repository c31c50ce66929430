"""Diagnostic controllers that bound the closed-loop benchmark: a floor and a ceiling (issue 13).

* :class:`BlindController`, the floor: no sonar and no DVL feedback. It steers by the goal
  displacement alone (the one quantity every controller gets): the reactive law of
  :mod:`aquajepa.control.reactive` with its sensing removed, i.e. surge/sway/heave coefficients
  ``0.75 v*`` (v* the planner's target velocity, capped at 0.40 m/s) and the same turn toward the
  goal, through the shared thruster patterns, clipped at 0.45. A benchmark that this controller
  passes does not test sensing or prediction.
* :class:`OraclePredictor`, the ceiling: a :class:`~aquajepa.control.planner.Predictor` whose
  model is the simulator itself. Each candidate is rolled out K = 5 commands (0.5 s, each through
  the environment's 5 physics substeps, as ``UnderwaterEnv.step``) from a copy of the true world
  (``mj_copyData`` into scratch data; current, efficiencies and everything else as in the live
  environment); it returns the true body-velocity change and the range-intensity profile of the
  sonar rendered at t+K in that copy (:func:`aquajepa.data.windows.sonar_profile`, as the
  training targets; the sensor noise of step t+K, as the live sonar would draw it). With the
  shared planner (:class:`OracleController`: same candidates, cost J and 2 Hz replanning, no
  residual) it is what any world model can reach with this planner.

The oracle reads the live :class:`~aquajepa.sim.BatchedUnderwaterEnv`, so it is built together
with it: pass :meth:`OracleController.env_factory` (or :func:`oracle_env_factory`) as the
``env_factory`` of ``run_episodes``.

Cost (one thread, B = 1, default sensors with a 96 x 128 sonar fan, on the shared 2-core
development machine): about 65 ms of CPU per replan (62-81 ms, p10-p90, two 55 s scenarios),
25-45 ms of it physics (up to 59 x 5 env steps of 5 substeps), the rest one sonar render per
distinct candidate; wall time 70-160 ms per replan with the machine's load (5.5-6.5). A 55 s
episode (110 replans) costs about 7 CPU-s. B environments cost B times that (sequential
rollouts). See docs/planner.md.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence

import numpy as np
import torch

from aquajepa.control.candidates import PrimitiveBasis
from aquajepa.control.reactive import ReactiveGains, reactive_command
from aquajepa.control.rollout import PlannerController, ReactiveController

# The reactive law without its senses: no DVL feedback, no sonar braking or sidestep. Its
# feed-forward gain is NOMINAL_AMPLITUDE / VELOCITY_CAP = 0.75 command units per m/s.
BLIND_GAINS = ReactiveGains(feedback=0.0, brake=0.0, sidestep=0.0)


def blind_command(basis: PrimitiveBasis, goal_body: torch.Tensor, gains: ReactiveGains = BLIND_GAINS
                  ) -> torch.Tensor:
    """Blind commands (B, 8), |u| <= 0.45, from the body-frame goal displacement (B, 3) m alone."""
    batch = goal_body.shape[0]
    no_echo = torch.zeros(batch, 3, 3)  # an empty sonar fan: no sector is occupied
    return reactive_command(basis, goal_body, torch.zeros(batch, 3), torch.zeros(batch, dtype=torch.bool),
                            no_echo, gains)


class BlindController(ReactiveController):
    """The floor of the benchmark: goal-seeking by the goal displacement alone (module docstring);
    the reactive controller with its senses removed."""

    needs_images = False  # reads neither camera nor sonar

    def act(self, obs: dict[str, np.ndarray], goal_body: np.ndarray, dvl_valid: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
        """(N, 8) commands held until the next replan and (N,) candidate index -1 (no library)."""
        del obs, dvl_valid  # blind: no sensor is read
        command = blind_command(self.basis, torch.from_numpy(np.asarray(goal_body, dtype=np.float32)))
        return command.numpy().astype(np.float64), np.full(len(goal_body), -1)


class OraclePredictor:
    """Exact simulator rollouts of every candidate from the live world (module docstring).

    ``__call__(inputs, candidates (B, C, K, 8), dt)`` -> ``{"dv": (1, B, C, 3) m/s,
    "sonar_profile": (1, B, C, 32)}`` (M = 1 member); ``inputs`` and ``dt`` are ignored (the
    world holds the state; K commands of 0.1 s). ``sonar=False`` returns a zero profile and skips
    the rendering (open-water tests, where no echo reaches the near range). Bind the live batched
    environment with the constructor or :meth:`bind` before the first call.
    """

    image_size: tuple[int, int] | None = None  # no model inputs: the planner need not render images for it

    def __init__(self, batched_env=None, sonar: bool = True) -> None:
        self.sonar = bool(sonar)
        self.envs: list = []
        self.scratch: list = []
        if batched_env is not None:
            self.bind(batched_env)

    def bind(self, batched_env) -> None:
        """Read the worlds of ``batched_env`` (a :class:`~aquajepa.sim.BatchedUnderwaterEnv`)."""
        import mujoco  # after aquajepa.sim, which picks the OpenGL backend before MuJoCo loads

        self.envs = list(batched_env.envs)
        self.scratch = [mujoco.MjData(env.model) for env in self.envs]

    def rollout(self, index: int, sequence: np.ndarray) -> np.ndarray:
        """True body-velocity change (3,) m/s after executing ``sequence`` (K, 8) from environment
        ``index``'s current state; the live environment is left untouched."""
        return self._rollout(index, sequence, with_sonar=False)[0]

    def rollout_with_sonar(self, index: int, sequence: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dv (3,) m/s, sonar profile (32,)) of ``sequence`` (K, 8); the profile is that of the
        sonar rendered at t+K in the copied world."""
        from aquajepa.data.windows import sonar_profile

        dv, image = self._rollout(index, sequence, with_sonar=True)
        assert image is not None  # with_sonar=True renders it
        return dv, sonar_profile(image)

    def _rollout(self, index: int, sequence: np.ndarray, with_sonar: bool,
                 thrust_cache: dict[bytes, object] | None = None, echoes_only: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
        """(dv (3,), raw sonar image (beams, bins) at t+K or None). ``thrust_cache`` maps a
        command's bytes to its thruster drive for this environment (commands repeat across the
        library: a hold is one command five times)."""
        import mujoco

        from aquajepa.sim.sensors import noise_rng

        live, scratch = self.envs[index], self.scratch[index]
        mujoco.mj_copyData(scratch, live.model, live.data)
        # A shallow copy shares the model, sensors and dynamics with the live env but owns its
        # attributes, so its physics runs on the scratch data and the live env never moves.
        world = copy.copy(live)
        world.data = scratch
        before = _body_velocity(world)
        sequence = np.ascontiguousarray(sequence, dtype=np.float64)
        cache = {} if thrust_cache is None else thrust_cache
        for command in sequence:
            key = command.tobytes()
            if key not in cache:
                cache[key] = _thrust(world, command)
            world._integrate(cache[key])
        dv = _body_velocity(world) - before
        if not with_sonar:
            return dv, None
        if echoes_only:  # the caller adds the step's noise to all candidates at once
            return dv, world.sonar.echoes(scratch)
        # The sonar the live env would render at t+K: same sensor, same noise stream of that step.
        step = live.step_index + len(sequence)
        return dv, world.sonar.observe(scratch, noise_rng(world.scenario.seed, step, "sonar"))

    def __call__(self, inputs: dict[str, torch.Tensor], candidates: torch.Tensor,
                 dt: torch.Tensor) -> dict[str, torch.Tensor]:
        from aquajepa.data.windows import sonar_profile
        from aquajepa.sim.sensors import noise_rng

        del inputs, dt
        batch, count = candidates.shape[:2]
        if batch != len(self.envs):
            raise ValueError(f"candidates: batch of {batch} environments, the oracle is bound to {len(self.envs)} "
                             "(build the env with oracle_env_factory)")
        sequences = candidates.double().numpy()
        dv = np.zeros((batch, count, 3))
        profile = np.zeros((batch, count, 32), dtype=np.float32)
        for b in range(batch):
            # Identical candidates (neutral and a braking pulse at rest, a previous hold that
            # repeats a primitive) are rolled out once.
            unique, inverse = np.unique(sequences[b].reshape(count, -1), axis=0, return_inverse=True)
            cache: dict[bytes, object] = {}
            rolled = [self._rollout(b, seq.reshape(sequences.shape[2:]), self.sonar, cache, echoes_only=True)
                      for seq in unique]
            dv[b] = np.stack([r[0] for r in rolled])[inverse.reshape(-1)]
            if self.sonar:
                # Every candidate world is at step t+K, whose sonar noise is one draw: noise, blur
                # and gain run once over the stack (each image equals Sonar.observe of its world).
                live = self.envs[b]
                step = live.step_index + sequences.shape[2]
                images = live.sonar.add_noise(np.stack([r[1] for r in rolled if r[1] is not None]),
                                              noise_rng(live.scenario.seed, step, "sonar"))
                profile[b] = sonar_profile(images)[inverse.reshape(-1)]
        return {"dv": torch.as_tensor(dv, dtype=torch.float32)[None],
                "sonar_profile": torch.as_tensor(profile)[None]}


def _thrust(env, command: np.ndarray):
    """The thruster drive of one command (8,) (``vehicle.ThrusterDrive``: the body wrench at each
    substep's inflow), as ``UnderwaterEnv.step`` builds it for its physics substeps (``env._integrate``). ``tests/control/test_diagnostics.py``
    checks the rollout against the env's own ``step``, so a change of the step's physics shows."""
    return env.drive(command)


def _body_velocity(env) -> np.ndarray:
    """Linear velocity (3,) m/s of the vehicle in its body frame (world velocity rotated by R^T)."""
    return env.data.xmat[env.body].reshape(3, 3).T @ env.data.qvel[:3]


def oracle_env_factory(oracle: OraclePredictor, params=None) -> Callable[[Sequence, object], object]:
    """``env_factory(scenarios, sensors)`` for ``run_episodes``: builds the batched env (vehicle
    ``params``, default ``BLUEROV2_HEAVY``) and binds ``oracle`` to it."""

    def make(scenarios: Sequence, sensors):
        from aquajepa.sim import BatchedUnderwaterEnv
        from aquajepa.sim.vehicle import BLUEROV2_HEAVY

        env = BatchedUnderwaterEnv(list(scenarios), sensors, params or BLUEROV2_HEAVY)
        oracle.bind(env)
        return env

    return make


class OracleController(PlannerController):
    """The shared planner driven by the :class:`OraclePredictor`, without residual (the model is
    exact): ``PlannerController(OraclePredictor(), basis, use_residual=False)``.

    ``execution``: how the chosen candidate runs (see ``select_sequence``), the same option as the
    learned planners'. ``params``: the vehicle of the env it builds (default ``BLUEROV2_HEAVY``). Run it with
    ``run_episodes(controller, scenarios, sensors, env_factory=controller.env_factory)``.
    """

    def __init__(self, basis: PrimitiveBasis, execution: str = "sequence", sonar: bool = True,
                 params=None) -> None:
        self.oracle = OraclePredictor(sonar=sonar)
        super().__init__(self.oracle, basis, use_residual=False, execution=execution)
        self.env_factory = oracle_env_factory(self.oracle, params)
