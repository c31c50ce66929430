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

How a call runs is in :class:`OraclePredictor`: identical candidates once, shared command
prefixes once, the candidate worlds of one depth stepped together, their sonars as one stack;
each step exact, so the predictions equal rolling every candidate out alone through the env's
own step, bit for bit (``tests/benchmark/test_diagnostics.py``).

Cost (one thread, B = 1, default sensors with a 96 x 128 sonar fan; ``benchmarks/oracle_cost.py``
on six 55 s scenarios, the shared 2-core development machine at load 7-8.5): median 4.5-5.7
CPU-s per 55 s episode (110 replans, 40-50 ms each), against 10.0-10.3 CPU-s for the
one-candidate-at-a-time rollouts it replaced, measured alternately in the same session, with
identical decisions and trajectories. About a third is physics (up to 59 x 5 env steps of 5
substeps: the forces of all candidate worlds in one numpy pass per substep, one ``mj_step``
each), the rest the sonar: one ray fan of 1,536 rays per distinct candidate (``mj_multiRay``,
about 0.14 ms each, the largest single cost) and the noise and blur of the stack. Memory: one
``MjData`` per distinct candidate and environment (about 45 MB resident per environment), so the study
runner keeps the oracle's lockstep batches small (``studies.BATCH_LIMITS``). B environments
cost B times one. See docs/planner.md.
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

    How a call runs (each step exact, so the result equals rolling every candidate out alone
    through the env's own step, bit for bit; ``tests/benchmark/test_diagnostics.py``): identical
    candidates are rolled out once; candidates that share their first k commands share those k
    steps (a prefix tree: a world is copied, ``mj_copyData``, where two prefixes part); the
    worlds of one depth step together (``UnderwaterEnv.integrate_copies``: the hydrodynamic and
    thruster forces of all of them at once, one ``mj_step`` each); the sonars of all candidate
    worlds at t+K are cast (``Sonar.echoes_many``) and their noise, blur and gain run once over
    the stack (one step's noise draw). :meth:`rollout` and :meth:`rollout_with_sonar` are the
    plain one-candidate path (``UnderwaterEnv._integrate``), kept as the reference.
    """

    image_size: tuple[int, int] | None = None  # no model inputs: the planner need not render images for it

    def __init__(self, batched_env=None, sonar: bool = True) -> None:
        self.sonar = bool(sonar)
        self.envs: list = []
        self.scratch: list[list] = []  # per environment: the candidate worlds (MjData), grown as needed
        if batched_env is not None:
            self.bind(batched_env)

    def bind(self, batched_env) -> None:
        """Read the worlds of ``batched_env`` (a :class:`~aquajepa.sim.BatchedUnderwaterEnv`)."""
        import mujoco  # after aquajepa.sim, which picks the OpenGL backend before MuJoCo loads

        self.envs = list(batched_env.envs)
        self.scratch = [[mujoco.MjData(env.model)] for env in self.envs]

    def rollout(self, index: int, sequence: np.ndarray) -> np.ndarray:
        """True body-velocity change (3,) m/s after executing ``sequence`` (K, 8) from environment
        ``index``'s current state, one command at a time through the env's own physics step; the
        live environment is left untouched."""
        return self._rollout(index, sequence, with_sonar=False)[0]

    def rollout_with_sonar(self, index: int, sequence: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dv (3,) m/s, sonar profile (32,)) of ``sequence`` (K, 8) as :meth:`rollout`; the
        profile is that of the sonar rendered at t+K in the copied world."""
        from aquajepa.data.windows import sonar_profile

        dv, image = self._rollout(index, sequence, with_sonar=True)
        assert image is not None  # with_sonar=True renders it
        return dv, sonar_profile(image)

    def _rollout(self, index: int, sequence: np.ndarray, with_sonar: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """(dv (3,), sonar image (beams, bins) at t+K or None) of one candidate, the reference path."""
        import mujoco

        from aquajepa.sim.sensors import noise_rng

        live, scratch = self.envs[index], self.scratch[index][0]
        mujoco.mj_copyData(scratch, live.model, live.data)
        # A shallow copy shares the model, sensors and dynamics with the live env but owns its
        # attributes, so its physics runs on the scratch data and the live env never moves.
        world = copy.copy(live)
        world.data = scratch
        before = _body_velocity(world)
        sequence = np.ascontiguousarray(sequence, dtype=np.float64)
        for command in sequence:
            world._integrate(world.drive(command))
        dv = _body_velocity(world) - before
        if not with_sonar:
            return dv, None
        # The sonar the live env would render at t+K: same sensor, same noise stream of that step.
        step = live.step_index + len(sequence)
        return dv, world.sonar.observe(scratch, noise_rng(world.scenario.seed, step, "sonar"))

    def _candidate_worlds(self, index: int, sequences: np.ndarray) -> list:
        """The worlds (MjData) at t+K of distinct ``sequences`` (U, K, 8) from environment
        ``index``'s state, in order, by the prefix tree of the class docstring."""
        import mujoco

        live, pool = self.envs[index], self.scratch[index]
        count, horizon = sequences.shape[:2]
        while len(pool) < count:
            pool.append(mujoco.MjData(live.model))
        mujoco.mj_copyData(pool[0], live.model, live.data)
        worlds, parent_of = [pool[0]], np.zeros(count, dtype=np.int64)  # the root: the live state
        spare = 1
        for k in range(horizon):
            # Prefix ids at depth k+1; each prefix continues its parent's world (the first child
            # takes it over, the others get copies, all before anything steps).
            _, first, prefix = np.unique(sequences[:, :k + 1].reshape(count, -1), axis=0,
                                         return_index=True, return_inverse=True)
            children, continued = [], set()
            for member in first:
                parent = int(parent_of[member])
                if parent in continued:
                    child = pool[spare]
                    spare += 1
                    mujoco.mj_copyData(child, live.model, worlds[parent])
                else:
                    child = worlds[parent]
                    continued.add(parent)
                children.append(child)
            live.integrate_copies(children, sequences[first, k])
            worlds, parent_of = children, prefix.reshape(-1)
        return [worlds[int(p)] for p in parent_of]

    def __call__(self, inputs: dict[str, torch.Tensor], candidates: torch.Tensor,
                 dt: torch.Tensor) -> dict[str, torch.Tensor]:
        from aquajepa.data.windows import sonar_profile
        from aquajepa.sim.sensors import noise_rng

        del inputs, dt
        batch, count, horizon = candidates.shape[:3]
        if batch != len(self.envs):
            raise ValueError(f"candidates: batch of {batch} environments, the oracle is bound to {len(self.envs)} "
                             "(build the env with oracle_env_factory)")
        sequences = candidates.double().numpy()
        dv = np.zeros((batch, count, 3))
        profile = np.zeros((batch, count, 32), dtype=np.float32)
        for b, live in enumerate(self.envs):
            # Identical candidates (neutral and a braking pulse at rest, a previous hold that
            # repeats a primitive) are rolled out once.
            unique, inverse = np.unique(sequences[b].reshape(count, -1), axis=0, return_inverse=True)
            inverse = inverse.reshape(-1)
            worlds = self._candidate_worlds(b, unique.reshape(-1, horizon, sequences.shape[3]))
            before = _body_velocity(live)
            dv[b] = np.stack([_body_velocity(live, world) - before for world in worlds])[inverse]
            if self.sonar:
                # Every candidate world is at step t+K, whose sonar noise is one draw: noise, blur
                # and gain run once over the stack (each image equals Sonar.observe of its world).
                images = live.sonar.add_noise(live.sonar.echoes_many(worlds),
                                              noise_rng(live.scenario.seed, live.step_index + horizon, "sonar"))
                profile[b] = sonar_profile(images)[inverse]
        return {"dv": torch.as_tensor(dv, dtype=torch.float32)[None],
                "sonar_profile": torch.as_tensor(profile)[None]}


def _body_velocity(env, data=None) -> np.ndarray:
    """Linear velocity (3,) m/s of the vehicle in its body frame (world velocity rotated by R^T),
    in ``data`` (a copy of the env's world; default the env's own)."""
    data = env.data if data is None else data
    return data.xmat[env.body].reshape(3, 3).T @ data.qvel[:3]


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
