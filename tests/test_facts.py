"""The cross-stage facts agree with the stages that produce and consume them."""

from __future__ import annotations

import numpy as np

from aquajepa import facts


def test_the_dvl_entries_are_the_dvl_fields():
    assert [facts.PROPRIO_FIELDS[i] for i in facts.DVL_PROPRIO_INDICES] == ["dvl_vx", "dvl_vy", "dvl_vz", "altitude"]
    assert facts.PROPRIO_FIELDS[facts.DVL_VELOCITY] == ("dvl_vx", "dvl_vy", "dvl_vz")
    assert facts.PROPRIO_DIM == 15 and facts.FACTORIAL_CELLS == 24


def test_the_simulator_observes_and_steps_in_the_facts_layout():
    import aquajepa.sim as sim

    scenario = next(s for s in sim.factorial_scenarios(1) if s.layout == "open_arc")
    env = sim.UnderwaterEnv(scenario, sim.SensorConfig(image_height=16, image_width=20))
    obs, info = env.reset(observe=False)
    assert obs["proprio"].shape == (facts.PROPRIO_DIM,) and obs["mask"].shape == (len(facts.MASK_FIELDS),)
    assert env.action_space.shape == (facts.ACTION_DIM,)
    assert np.isclose(obs["proprio"][facts.DVL_ALTITUDE], 0.0) != info["dvl_valid"]  # altitude only with lock
    obs, _, _, _, info = env.step(np.zeros(facts.ACTION_DIM), observe=False)
    assert np.isclose(info["time"], facts.CONTROL_DT)
    env.close()
    assert tuple(sim.EVALUATION_LAYOUTS) == facts.EVALUATION_LAYOUTS
    assert len({s.scenario_id.rsplit("/", 1)[0] for s in sim.factorial_scenarios(1)}) == facts.FACTORIAL_CELLS
