"""Shared fixtures of the control tests: the oracle predictor and small open-water scenarios."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from aquajepa.sim import factorial_scenarios
from aquajepa.sim.vehicle import thrust_wrench


class OraclePredictor:
    """Exact simulator rollouts: copies each environment's MuJoCo state and integrates every candidate.

    Returns the true change of body velocity after the K commands (M = 1 member) and a zero sonar
    profile (open water). It reads the live ``BatchedUnderwaterEnv``, so it is only an oracle.
    """

    image_size = None

    def __init__(self, batched_env) -> None:
        import mujoco  # after aquajepa.sim, which picks the OpenGL backend before MuJoCo loads

        self.envs = batched_env.envs
        self.scratch = [mujoco.MjData(e.model) for e in self.envs]

    def rollout(self, index: int, sequence: np.ndarray) -> np.ndarray:
        """True body-velocity change (3,) after executing ``sequence`` (K, 8) from the current state."""
        import mujoco

        env, scratch = self.envs[index], self.scratch[index]
        saved = env.data
        mujoco.mj_copyData(scratch, env.model, saved)
        before = saved.xmat[env.body].reshape(3, 3).T @ saved.qvel[:3]
        env.data = scratch
        try:
            for command in sequence:
                env._integrate(thrust_wrench(command, env.efficiency, env.params).tolist())
            after = scratch.xmat[env.body].reshape(3, 3).T @ scratch.qvel[:3]
        finally:
            env.data = saved
        return after - before

    def __call__(self, inputs, candidates, dt):
        b, c = candidates.shape[:2]
        seqs = candidates.double().numpy()
        dv = np.array([[self.rollout(i, seqs[i, j]) for j in range(c)] for i in range(b)])
        return {"dv": torch.as_tensor(dv, dtype=torch.float32)[None],
                "sonar_profile": torch.zeros(1, b, c, 32)}


@pytest.fixture(scope="session")
def open_water_scenario():
    """4 m south of the open-arc goal, facing it; the nearest pillar is > 2 m off the path. 16 s,
    DVL lost 5-8 s."""
    base = next(s for s in factorial_scenarios(1) if s.scenario_id == "open_arc/j0.10/nominal/r0")
    return replace(base, initial_pose=(11.0, -4.0, -2.0, np.pi / 2), duration=16.0,
                   dvl_loss_windows=((5.0, 8.0),))


@pytest.fixture(scope="session")
def oracle_class():
    return OraclePredictor
