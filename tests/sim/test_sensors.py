"""Sensors: optics degrade with turbidity, sonar range bins, DVL schedule, contacts."""

import numpy as np
import pytest

from aquajepa.sim import Layout, Obstacle, Scenario, UnderwaterEnv, factorial_scenarios

WALL_X = 5.0


def _wall_layout(x: float = WALL_X) -> Layout:
    wall = Obstacle("box", x, 0.0, (0.2, 3.0), reflectivity=0.9)
    return Layout("open_water", (0.0, 0.0, -2.0, 0.0), (10.0, 0.0, -2.0), (wall,))


def _contrast(image: np.ndarray) -> float:
    """Mean edge contrast: mean absolute neighbour difference of the grey level over its mean."""
    gray = image.astype(float).mean(axis=2)
    edges = np.abs(np.diff(gray, axis=0)).mean() + np.abs(np.diff(gray, axis=1)).mean()
    return float(edges / gray.mean())


@pytest.mark.parametrize("layout", ["open_arc", "east_corridor", "north_slalom"])
def test_contrast_falls_monotonically_with_jerlov(layout):
    base = next(s for s in factorial_scenarios(1) if s.layout == layout)
    contrasts = []
    for t in (0.10, 0.15, 0.20, 0.25):
        env = UnderwaterEnv(base.with_changes(jerlov=t))
        obs, _ = env.reset()
        contrasts.append(_contrast(obs["camera"]))
        env.close()
    assert all(a > b for a, b in zip(contrasts, contrasts[1:], strict=False)), contrasts
    assert contrasts[0] > 1.5 * contrasts[-1]


def test_sonar_peak_in_bin_of_obstacle_range():
    env = UnderwaterEnv(Scenario(layout="open_water"), layout=_wall_layout())
    obs, info = env.reset()
    sonar_x = info["position"][0] + env.params.sonar_position[0]
    # Range along the sonar's acoustic axis (tilted down) to the wall face.
    true_range = (WALL_X - 0.2 - sonar_x) / np.cos(np.radians(env.sensors.sonar_tilt))
    expected = env.sonar.bin_of_range(true_range)
    centre = env.sensors.sonar_beams // 2
    profile = obs["sonar"][centre - 3:centre + 3].mean(axis=0)
    assert abs(int(np.argmax(profile)) - expected) <= 1
    assert profile.max() > 0.5
    # Independent of optical turbidity: the same pose in murky water gives the same sonar image.
    murky = UnderwaterEnv(Scenario(layout="open_water", jerlov=0.9), layout=_wall_layout())
    assert np.array_equal(murky.reset()[0]["sonar"], obs["sonar"])
    env.close()
    murky.close()


def test_dvl_invalid_exactly_inside_scheduled_windows():
    windows = ((1.0, 1.5), (2.0, 2.5))
    scenario = Scenario(layout="open_water", duration=3.0, dvl_loss_windows=windows)
    env = UnderwaterEnv(scenario)
    env.reset(observe=False)
    for _ in range(30):
        obs, _, _, _, info = env.step(np.full(8, 0.1), observe=False)
        inside = any(a <= info["time"] < b for a, b in windows)
        assert info["dvl_valid"] is (not inside), info["time"]
        if inside:
            assert np.all(obs["proprio"][[0, 1, 2, 14]] == 0.0)
        else:
            assert obs["proprio"][14] == pytest.approx(3.0, abs=0.3)  # altitude over the 5 m seabed


def test_driving_into_obstacle_collides_and_does_not_pass_through():
    env = UnderwaterEnv(Scenario(layout="open_water"), layout=_wall_layout(2.5))
    env.reset(observe=False)
    collided, max_front = False, -np.inf
    for _ in range(80):
        _, _, _, _, info = env.step(np.array([1.0, 1.0, 1.0, 1.0, 0, 0, 0, 0]), observe=False)
        collided = collided or info["collision"]
        max_front = max(max_front, info["position"][0] + env.params.hull_half_size[0])
    assert collided
    assert max_front < 2.5 - 0.2 + 0.05
    assert info["min_clearance"] < 0.05


def test_proprio_layout_and_units_at_rest():
    env = UnderwaterEnv(Scenario(layout="open_water"))
    obs, _ = env.reset(observe=False)
    p = obs["proprio"]
    assert p.dtype == np.float32 and p.shape == (15,)
    assert np.allclose(p[:3], 0.0, atol=0.01)  # DVL velocity
    assert p[8] == pytest.approx(9.81, abs=0.1)  # specific force on z at rest
    assert np.linalg.norm(p[9:13]) == pytest.approx(1.0, abs=1e-3)
    assert p[13] == pytest.approx(2.0 * 1025 * 9.81, rel=0.01)  # gauge pressure at 2 m, Pa
    assert p[14] == pytest.approx(3.0, abs=0.2)


def test_echoes_and_noise_of_many_worlds_equal_each_world_alone():
    # Sonar.echoes_many (the oracle's candidate worlds) and a stacked Sonar.add_noise (one step's
    # noise draw, NOISE_CHUNK images per pass) give each world's own echoes and observe, bit for bit;
    # the blur equals the plain separable sum of shifted images.
    import mujoco

    from aquajepa.sim.sensors import NOISE_CHUNK, SensorConfig, blur2d, gaussian_kernel, noise_rng

    scenario = next(s for s in factorial_scenarios(1) if s.layout == "north_slalom")
    env = UnderwaterEnv(scenario, SensorConfig(image_height=24, image_width=32))
    env.reset(observe=False)
    rng = np.random.default_rng(0)
    worlds = []
    for _ in range(2 * NOISE_CHUNK + 1):
        data = mujoco.MjData(env.model)
        mujoco.mj_copyData(data, env.model, env.data)
        data.qpos[:2] += rng.uniform(-2.0, 6.0, 2)
        yaw = rng.uniform(-1.0, 1.0)
        data.qpos[3:7] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
        mujoco.mj_kinematics(env.model, data)
        worlds.append(data)
    many = env.sonar.echoes_many(worlds)
    alone = np.stack([env.sonar.echoes(data) for data in worlds])
    assert many.tobytes() == alone.tobytes() and (alone > 0).mean() > 0.01
    images = env.sonar.add_noise(many, noise_rng(scenario.seed, 9, "sonar"))
    for data, image in zip(worlds, images, strict=True):
        assert image.tobytes() == env.sonar.observe(data, noise_rng(scenario.seed, 9, "sonar")).tobytes()
    kernel = gaussian_kernel(3, 0.6)
    padded = np.pad(alone, [(0, 0), (1, 1), (1, 1)], mode="edge")
    rows = sum(kernel[i] * padded[..., i:i + alone.shape[2]] for i in range(3))
    plain = sum(kernel[i] * rows[..., i:i + alone.shape[1], :] for i in range(3))
    assert blur2d(alone, kernel).tobytes() == plain.tobytes()
