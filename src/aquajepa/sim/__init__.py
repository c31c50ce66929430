"""Embedded underwater simulator: BlueROV2 Heavy in MuJoCo scenes with camera, imaging sonar,
IMU, DVL and pressure. Start with ``Scenario`` and ``UnderwaterEnv``; see docs/simulator.md."""

from aquajepa.facts import CONTROL_DT, PROPRIO_FIELDS
from aquajepa.sim import gl  # noqa: F401  (selects the OpenGL backend before MuJoCo loads)
from aquajepa.sim.env import (
    BatchedUnderwaterEnv,
    UnderwaterEnv,
    check_action,
    stack_dicts,
)
from aquajepa.sim.scenarios import (
    DVL_LOSS_WINDOWS,
    JERLOV_LEVELS,
    REGIMES,
    Lighting,
    Scenario,
    factorial_scenarios,
    sample_training_scenario,
    scenario_cell,
)
from aquajepa.sim.scene import EVALUATION_LAYOUTS, TRAINING_LAYOUTS, Layout, Obstacle, build_layout
from aquajepa.sim.sensors import SensorConfig

__all__ = [
    "CONTROL_DT", "DVL_LOSS_WINDOWS", "EVALUATION_LAYOUTS", "JERLOV_LEVELS", "PROPRIO_FIELDS", "REGIMES",
    "TRAINING_LAYOUTS", "BatchedUnderwaterEnv", "Layout", "Lighting", "Obstacle", "Scenario", "SensorConfig",
    "UnderwaterEnv", "build_layout", "check_action", "factorial_scenarios", "sample_training_scenario",
    "scenario_cell", "stack_dicts",
]

ENV_ID = "AquaJEPA/BlueROV2-v0"


def _register() -> None:
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point="aquajepa.sim.env:UnderwaterEnv")


_register()
