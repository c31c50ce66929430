"""Shared fixtures of the control tests: the oracle predictor (open water) and small open-water scenarios."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from aquajepa.benchmark.diagnostics import OraclePredictor
from aquajepa.sim import factorial_scenarios


class OpenWaterOracle(OraclePredictor):
    """The package's exact-rollout oracle without its sonar part (a zero profile): the open-water
    tests compute the planner cost by hand without the near-range term."""

    def __init__(self, batched_env=None) -> None:
        super().__init__(batched_env, sonar=False)


@pytest.fixture(scope="session")
def open_water_scenario():
    """A nominal factorial world (current, lighting, noise of open_arc/j0.10/nominal/r0) without
    obstacles: 4 m south of the goal (10, 0, -2), facing it. 24 s (the paper's vehicle covers the
    4 m at about 0.3 m/s after a 1.5 s rise), DVL lost 5-8 s."""
    base = next(s for s in factorial_scenarios(1) if s.scenario_id == "open_arc/j0.10/nominal/r0")
    return replace(base, layout="open_water", initial_pose=(10.0, -4.0, -2.0, np.pi / 2), duration=24.0,
                   dvl_loss_windows=((5.0, 8.0),), scenario_id="open_water/j0.10/nominal/r0")


@pytest.fixture(scope="session")
def oracle_class():
    return OpenWaterOracle
