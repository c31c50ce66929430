"""Environment API: validation, determinism, batching, factorial design, registration."""

import math

import gymnasium
import numpy as np
import pytest

import aquajepa.sim as sim
from aquajepa.sim import BatchedUnderwaterEnv, Scenario, SensorConfig, UnderwaterEnv, factorial_scenarios

SMALL = SensorConfig(image_height=24, image_width=32, sonar_beams=24, sonar_bins=32)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"layout": "atlantis"}, "layout"),
    ({"layout": "open_arc", "jerlov": 1.5}, "jerlov"),
    ({"layout": "open_arc", "jerlov": -0.1}, "jerlov"),
    ({"layout": "open_arc", "duration": -1.0}, "duration"),
    ({"layout": "open_arc", "thruster_efficiency": (1.0,) * 7}, "thruster_efficiency"),
    ({"layout": "open_arc", "dvl_loss_windows": ((5.0, 2.0),)}, "dvl_loss_windows"),
])
def test_bad_scenario_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        Scenario(**kwargs)


@pytest.mark.parametrize("action", [np.full(8, 1.2), np.array([np.nan] + [0.0] * 7), np.zeros(7)])
def test_bad_action_names_the_field(action):
    env = UnderwaterEnv(Scenario(layout="open_water"), SMALL)
    env.reset(observe=False)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


def _rollout(scenario, actions, observe_every=1):
    env = UnderwaterEnv(scenario, SMALL)
    obs, _ = env.reset()
    frames = [obs]
    for k, a in enumerate(actions):
        obs, *_ = env.step(a, observe=(k + 1) % observe_every == 0)
        frames.append(obs)
    env.close()
    return frames


def test_same_scenario_and_actions_are_bit_identical_and_render_schedule_free():
    scenario = factorial_scenarios(1)[5]
    actions = np.random.default_rng(0).uniform(-0.5, 0.5, size=(6, 8))
    a, b = _rollout(scenario, actions), _rollout(scenario, actions)
    for fa, fb in zip(a, b, strict=True):
        for key in fa:
            assert np.array_equal(fa[key], fb[key]), key
    sparse = _rollout(scenario, actions, observe_every=3)
    for key in ("camera", "sonar", "proprio"):
        assert np.array_equal(sparse[6][key], a[6][key]), key
    assert "camera" not in sparse[1]


def test_batched_env_matches_single_envs():
    scenarios = factorial_scenarios(1)[:3]
    actions = np.random.default_rng(1).uniform(-0.4, 0.4, size=(4, 3, 8))
    batch = BatchedUnderwaterEnv(scenarios, SMALL)
    obs, info = batch.reset()
    assert obs["camera"].shape == (3, 24, 32, 3) and info["goal"].shape == (3, 3)
    for a in actions:
        obs, reward, term, trunc, info = batch.step(a)
    batch.close()
    for i, scenario in enumerate(scenarios):
        single = _rollout(scenario, actions[:, i])
        assert np.array_equal(single[-1]["sonar"], obs["sonar"][i])
        assert np.array_equal(single[-1]["proprio"], obs["proprio"][i])
    with pytest.raises(ValueError, match="action"):
        BatchedUnderwaterEnv(scenarios, SMALL).step(np.zeros((2, 8)))


def test_factorial_design_has_120_stable_paired_scenarios():
    scenarios = factorial_scenarios(5)
    ids = [s.scenario_id for s in scenarios]
    assert len(scenarios) == 120 and len(set(ids)) == 120
    assert ids == [s.scenario_id for s in factorial_scenarios(5)]
    cells = {sim.scenario_cell(s) for s in scenarios}
    assert len(cells) == 24
    shifted = [s for s in scenarios if "/shifted/" in s.scenario_id]
    nominal = [s for s in scenarios if "/nominal/" in s.scenario_id]
    assert all(s.current_speed == 0.18 and all(0.82 <= e <= 0.88 for e in s.thruster_efficiency[:4])
               and s.thruster_efficiency[4:] == (1.0,) * 4 for s in shifted)
    assert all(s.current_speed == 0.08 and s.thruster_efficiency == (1.0,) * 8 for s in nominal)
    assert all(s.duration == 55.0 and s.dvl_loss_windows == ((10.0, 15.0), (25.0, 30.0), (40.0, 45.0))
               for s in scenarios)


def test_every_factorial_scenario_is_its_own_world_with_a_collision_free_offset_start():
    scenarios = factorial_scenarios(5)
    # Seeded from the whole id: 120 distinct seeds, current headings, lightings and start poses
    # (the old design, seeded by layout and replicate only, held 15 of each).
    assert len({s.seed for s in scenarios}) == 120
    assert len({round(s.current_heading, 9) for s in scenarios}) == 120
    assert len({s.resolved_lighting for s in scenarios}) == 120
    assert len({s.initial_pose for s in scenarios}) == 120
    shifted = [s.thruster_efficiency[:4] for s in scenarios if "/shifted/" in s.scenario_id]
    assert len(set(shifted)) == 60
    # Obstacle jitter differs between the cells of one layout and replicate.
    rep0 = [s for s in scenarios if s.layout == "open_arc" and s.scenario_id.endswith("/r0")]
    assert len({sim.build_layout(s.layout, s.seed).obstacles for s in rep0}) == 8
    for s in scenarios:
        nominal = sim.build_layout(s.layout, s.seed)
        x, y, z, yaw = s.initial_pose
        route = math.atan2(nominal.goal[1] - nominal.start[1], nominal.goal[0] - nominal.start[0])
        along = (x - nominal.start[0]) * math.cos(route) + (y - nominal.start[1]) * math.sin(route)
        across = -(x - nominal.start[0]) * math.sin(route) + (y - nominal.start[1]) * math.cos(route)
        assert abs(along) <= sim.scenarios.START_OFFSET_ALONG + 1e-12
        assert abs(across) <= sim.scenarios.START_OFFSET_ACROSS + 1e-12
        assert abs(yaw - nominal.start[3]) <= sim.scenarios.START_YAW_OFFSET + 1e-12
        assert z == nominal.start[2]
    # Replicates of one cell start from different poses; the start is collision-free and the
    # goal distance stays near the layout's.
    for cell in {sim.scenario_cell(s) for s in scenarios}:
        poses = [s.initial_pose for s in scenarios if sim.scenario_cell(s) == cell]
        assert len(set(poses)) == 5, cell
    tiny = SensorConfig(image_height=8, image_width=8, sonar_beams=8, sonar_bins=8, sonar_elevation_rays=4)
    for s in scenarios:
        env = UnderwaterEnv(s, tiny)
        _, info = env.reset(observe=False)
        assert np.allclose(info["position"], s.initial_pose[:3])
        assert info["min_clearance"] > 1.0, s.scenario_id
        # The layouts' 11-12 m routes x EVALUATION_ROUTE_SCALE 0.7, +-0.5 m of start offset.
        assert 7.2 <= info["distance_to_goal"] <= 8.9, s.scenario_id
        # Lever 4: the offset start's straight route is as clear as the layout's own, less 5 cm.
        designed = sim.scenarios.route_clearance(nominal := sim.build_layout(s.layout, s.seed), nominal.start[:2])
        assert sim.scenarios.route_clearance(nominal, s.initial_pose[:2]) >= designed - 0.05 - 1e-9, s.scenario_id


def test_evaluation_route_scale_shortens_the_route_and_keeps_its_clearances():
    from aquajepa.sim import scene

    assert scene.EVALUATION_ROUTE_SCALE == 0.7
    for name in scene.EVALUATION_LAYOUTS:
        drawn = scene._FIXED_BUILDERS[name](np.random.default_rng([5, 7]))  # build_layout's stream
        scaled = scene.build_layout(name, 5)
        start = np.array(drawn.start[:2])
        route = np.array(drawn.goal[:2]) - start
        unit = route / np.linalg.norm(route)
        normal = np.array([-unit[1], unit[0]])
        assert np.linalg.norm(np.array(scaled.goal[:2]) - start) == pytest.approx(0.7 * np.linalg.norm(route))
        for a, b in zip(drawn.obstacles, scaled.obstacles, strict=True):
            pa, pb = np.array([a.x, a.y]) - start, np.array([b.x, b.y]) - start
            assert pb @ normal == pytest.approx(pa @ normal)  # across the route: unchanged
            assert pb @ unit == pytest.approx(0.7 * (pa @ unit))  # along it: scaled
            assert b.size[1:] == a.size[1:] and b.kind == a.kind
            assert b.size[0] == pytest.approx(a.size[0] * (0.7 if a.kind == "box" else 1.0))


def test_goals_reachable_and_obstacles_near_the_path():
    for scenario in factorial_scenarios(2):
        env = UnderwaterEnv(scenario, SMALL)
        start = np.array(env.layout.start[:3])
        goal = env.goal
        assert np.linalg.norm(goal - start) <= 0.4 * 55 * 0.6
        # Some obstacle lies within 2 m of the straight start-goal segment.
        d = goal[:2] - start[:2]
        near = []
        for ob in env.layout.obstacles:
            p = np.array([ob.x, ob.y]) - start[:2]
            s = np.clip(p @ d / (d @ d), 0, 1)
            near.append(np.linalg.norm(p - s * d))
        assert min(near) < 2.0, scenario.scenario_id


def test_gymnasium_make_and_scenario_round_trip():
    scenario = factorial_scenarios(1)[0]
    assert Scenario.from_dict(scenario.to_dict()) == scenario
    env = gymnasium.make("AquaJEPA/BlueROV2-v0", scenario=scenario, sensors=SMALL)
    obs, info = env.reset()
    assert set(obs) == {"camera", "sonar", "proprio", "mask"}
    assert obs["camera"].dtype == np.uint8 and obs["sonar"].shape == (24, 32)
    obs, reward, terminated, truncated, info = env.step(np.zeros(8, dtype=np.float32))
    assert reward == pytest.approx(-info["distance_to_goal"])
    assert math.isclose(info["time"], 0.1)
    env.close()


def test_missing_gl_backend_names_the_package(monkeypatch):
    from aquajepa.sim import gl

    monkeypatch.setattr(gl, "BACKEND", None)
    monkeypatch.setattr(gl, "_contexts", {})
    env = UnderwaterEnv(Scenario(layout="open_water"), SensorConfig(image_height=20, image_width=28))
    with pytest.raises(RuntimeError, match="libosmesa6"):
        env.reset()


def _facing_first_pillar(gap: float = 0.5) -> tuple[Scenario, np.ndarray]:
    """An open-arc scenario whose vehicle starts ``gap`` m (hull to pillar surface) west of the
    first pillar, facing it, and the surge command that drives it there."""
    from aquajepa.sim.scene import build_layout
    from aquajepa.sim.vehicle import BLUEROV2_HEAVY, wrench_to_command

    base = Scenario(layout="open_arc", seed=3, duration=6.0)
    pillar = build_layout("open_arc", base.seed).obstacles[0]
    start_x = pillar.x - pillar.size[0] - BLUEROV2_HEAVY.hull_half_size[0] - gap
    scenario = base.with_changes(initial_pose=(start_x, pillar.y, -2.0, 0.0))
    return scenario, 0.6 * wrench_to_command(np.array([1.0, 0, 0, 0, 0, 0]))


def test_obstacle_and_seabed_contacts_are_reported_apart():
    scenario, surge = _facing_first_pillar()
    env = UnderwaterEnv(scenario)
    _, info = env.reset(observe=False)
    assert not info["obstacle_contact"] and not info["seabed_contact"] and not info["collision"]
    hits = []
    for _ in range(40):
        _, _, terminated, _, info = env.step(surge, observe=False)
        hits.append(info["obstacle_contact"])
        assert not info["seabed_contact"] and not terminated  # the env itself ends nothing
    assert any(hits) and info["collision"] == info["obstacle_contact"]
    # The seabed (at 5 m depth): start 0.05 m above it and push down.
    env = UnderwaterEnv(Scenario(layout="open_water", initial_pose=(0.0, 0.0, -4.82, 0.0), duration=3.0))
    env.reset(observe=False)
    down = np.array([0, 0, 0, 0, -0.6, -0.6, -0.6, -0.6])
    seabed = []
    for _ in range(10):
        _, _, _, _, info = env.step(down, observe=False)
        seabed.append(info["seabed_contact"])
        assert not info["obstacle_contact"]
    assert any(seabed) and info["collision"]


def test_copies_of_a_world_step_together_exactly_as_the_env_steps_alone():
    # The oracle's candidate worlds: copies of one env's state, each holding its own command, step
    # together (integrate_copies) and must end where the env's own physics step takes each, bit for
    # bit, against the pillar (contacts: the solver's warm start is part of the state) as in open water.
    import copy

    import mujoco

    scenario, surge = _facing_first_pillar()
    env = UnderwaterEnv(scenario)
    env.reset(observe=False)
    for _ in range(12):  # 0.2 s before it first touches the pillar
        env.step(surge, observe=False)
    rng = np.random.default_rng(3)
    commands = np.stack([surge, np.zeros(8), rng.uniform(-0.45, 0.45, 8), -surge])
    live = env.data.qpos.copy(), env.data.qvel.copy()
    copies = [mujoco.MjData(env.model) for _ in commands]
    for data in copies:
        mujoco.mj_copyData(data, env.model, env.data)
    twins = [copy.deepcopy(env) for _ in commands]
    contacts = 0
    for _ in range(5):
        env.integrate_copies(copies, commands)
        for twin, command in zip(twins, commands, strict=True):
            contacts += twin._integrate(twin.drive(command))[0]
    for data, twin in zip(copies, twins, strict=True):
        for field in ("qpos", "qvel", "qacc_warmstart", "xpos", "xmat", "geom_xpos"):
            assert getattr(data, field).tobytes() == getattr(twin.data, field).tobytes(), field
    assert contacts > 0  # the surging copy pressed against the pillar
    np.testing.assert_array_equal(env.data.qpos, live[0])  # the env itself did not move
    np.testing.assert_array_equal(env.data.qvel, live[1])
