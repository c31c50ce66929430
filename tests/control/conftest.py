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
    """4 m south of the open-arc goal, facing it; the nearest pillar is > 2 m off the path. 16 s,
    DVL lost 5-8 s."""
    base = next(s for s in factorial_scenarios(1) if s.scenario_id == "open_arc/j0.10/nominal/r0")
    return replace(base, initial_pose=(11.0, -4.0, -2.0, np.pi / 2), duration=16.0,
                   dvl_loss_windows=((5.0, 8.0),))


@pytest.fixture(scope="session")
def oracle_class():
    return OpenWaterOracle
