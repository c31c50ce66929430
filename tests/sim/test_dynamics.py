"""Vehicle dynamics against an independent integration of the same Fossen equations."""

import math

import numpy as np
import pytest

from aquajepa.sim import Scenario, UnderwaterEnv
from aquajepa.sim.frames import rotation_entries
from aquajepa.sim.vehicle import (
    BLUEROV2_HEAVY,
    BLUEROV2_HEAVY_T200,
    Hydrodynamics,
    ThrusterBank,
    ThrusterDrive,
    VehicleParams,
    thrust_curve,
    thrust_wrench,
    wrench_to_command,
)

# The Fossen-integration checks run on the T200 vehicle with von Benzon's damping (the numbers of
# docs/simulator.md); the paper's Stonefish thruster is checked below.
P = BLUEROV2_HEAVY_T200


def _fossen_reference(axis: int, force: float, t_end: float, dt: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """RK4 of (m + added mass) dv/dt = F - D_lin v - D_quad |v| v on one body axis (published coefficients).

    Pure numpy/Python, independent of the simulator: ``force`` N is the constant forced term
    (thrust, plus the net buoyancy in heave). Returns times (n,) s and speeds (n,) m/s.
    """
    m = P.mass + P.added_mass[axis]
    lin, quad = P.linear_damping[axis], P.quadratic_damping[axis]

    def f(v: float) -> float:
        return (force - lin * v - quad * abs(v) * v) / m

    n = int(round(t_end / dt))
    ts, vs = np.zeros(n + 1), np.zeros(n + 1)
    v = 0.0
    for i in range(n):
        k1 = f(v)
        k2 = f(v + 0.5 * dt * k1)
        k3 = f(v + 0.5 * dt * k2)
        k4 = f(v + dt * k3)
        v += dt * (k1 + 2 * k2 + 2 * k3 + k4) / 6
        ts[i + 1], vs[i + 1] = (i + 1) * dt, v
    return ts, vs


def _surge_reference(thrust: float, t_end: float, dt: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """RK4 of (m + X_udot) du/dt = T - X_u u - X_u|u| |u| u with the published coefficients."""
    return _fossen_reference(0, thrust, t_end, dt)


def _time_to_fraction(ts: np.ndarray, us: np.ndarray, fraction: float) -> float:
    target = fraction * us[-1]
    i = int(np.argmax(us >= target))
    return float(np.interp(target, us[i - 1:i + 1], ts[i - 1:i + 1]))


def _fine_env(scenario: Scenario) -> UnderwaterEnv:
    env = UnderwaterEnv(scenario, params=P)
    env.reset(observe=False)
    env.substeps = 1  # integrate one 0.02 s physics step at a time to resolve the time constant
    return env


def test_full_forward_terminal_speed_and_time_constant_match_fossen():
    command = wrench_to_command(np.array([1.0, 0, 0, 0, 0, 0]))
    thrust = thrust_wrench(command, np.ones(8), P)
    assert thrust[0] == pytest.approx(4 * 51.5 / math.sqrt(2), rel=1e-6)
    assert np.allclose(thrust[1:], 0.0, atol=1e-9)  # pure surge: no sway, heave or moments

    env = _fine_env(Scenario(layout="open_water"))
    dt = env.model.opt.timestep
    times, surge = [0.0], [0.0]
    for k in range(150):  # 3 s
        env._integrate(thrust.tolist())
        rot = env.data.xmat[env.body].reshape(3, 3)
        times.append((k + 1) * dt)
        surge.append(float((rot.T @ env.data.qvel[:3])[0]))
    ts, us = _surge_reference(thrust[0], 3.0)
    assert surge[-1] == pytest.approx(us[-1], rel=0.05)
    assert us[-1] == pytest.approx(0.969, abs=0.01)
    tau_sim = _time_to_fraction(np.array(times), np.array(surge), 1 - math.exp(-1))
    tau_ref = _time_to_fraction(ts, us, 1 - math.exp(-1))
    assert tau_sim == pytest.approx(tau_ref, rel=0.05)


def _body_speed_history(env: UnderwaterEnv, thrust: np.ndarray, axis: int, steps: int) -> np.ndarray:
    """Body-frame speed (steps + 1,) m/s on ``axis`` after each 0.02 s physics step at constant ``thrust``."""
    speeds = [0.0]
    for _ in range(steps):
        env._integrate(thrust.tolist())
        rot = env.data.xmat[env.body].reshape(3, 3)
        speeds.append(float((rot.T @ env.data.qvel[:3])[axis]))
    return np.array(speeds)


@pytest.mark.parametrize(("axis", "expected"), [(0, 0.969), (2, 0.964)], ids=["surge", "heave"])
def test_full_command_steady_state_matches_fine_step_fossen_integration(axis, expected):
    # The exact-step damping keeps the equilibrium F = (D_lin + D_quad |v|) v; damping only the
    # velocity exponentially and adding the thrust explicitly settled ~4 % fast (1.008, 1.000 m/s).
    wrench = np.zeros(6)
    wrench[axis] = 1.0
    thrust = thrust_wrench(wrench_to_command(wrench), np.ones(8), P)
    net_buoyancy = P.buoyancy - P.weight if axis == 2 else 0.0  # +2.3 N, acts along heave
    # Start 0.5 m above the seabed so the 2.5 s heave climb stays below the surface.
    env = _fine_env(Scenario(layout="open_water", initial_pose=(0.0, 0.0, -4.5, 0.0)))
    simulated = _body_speed_history(env, thrust, axis, steps=125)  # 2.5 s, > 15 time constants
    ts, reference = _fossen_reference(axis, thrust[axis] + net_buoyancy, 2.5)
    assert reference[-1] == pytest.approx(reference[-2000], rel=1e-6)  # settled: the last 0.2 s are flat
    assert reference[-1] == pytest.approx(expected, abs=5e-4)
    assert simulated[-1] == pytest.approx(reference[-1], rel=0.005)
    if axis == 0:  # the surge rise time from rest (63 %) is kept as well
        times = np.arange(len(simulated)) * env.model.opt.timestep
        tau_sim = _time_to_fraction(times, simulated, 1 - math.exp(-1))
        tau_ref = _time_to_fraction(ts, reference, 1 - math.exp(-1))
        assert tau_ref == pytest.approx(0.10, abs=0.005)
        assert tau_sim == pytest.approx(tau_ref, rel=0.02)


def test_zero_command_drifts_with_current():
    env = UnderwaterEnv(Scenario(layout="open_water", current_speed=0.1, current_heading=math.pi / 2))
    env.reset(observe=False)
    for _ in range(300):
        _, _, _, _, info = env.step(np.zeros(8), observe=False)
    vx, vy = info["velocity"][:2]
    assert vy == pytest.approx(0.1, abs=0.005)
    assert abs(vx) < 0.005


def _roll(quat) -> float:
    w, x, y, z = quat
    return math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))


def test_roll_disturbance_decays():
    env = UnderwaterEnv(Scenario(layout="open_water"))
    env.reset(observe=False)
    env.data.qvel[3] = 0.6  # rad/s roll kick
    rolls = []
    for _ in range(300):
        _, _, _, _, info = env.step(np.zeros(8), observe=False)
        rolls.append(_roll(info["quaternion"]))
    rolls = np.abs(rolls)
    assert rolls[:50].max() > 0.1
    assert rolls[250:].max() < 0.5 * rolls[:50].max()


def test_at_rest_moves_no_more_than_documented():
    # Documented in docs/simulator.md: +2.3 N net buoyancy -> rises at <= 0.06 m/s, no horizontal drift.
    env = UnderwaterEnv(Scenario(layout="open_water"))
    _, info0 = env.reset(observe=False)
    for _ in range(100):
        _, _, _, _, info = env.step(np.zeros(8), observe=False)
    moved = info["position"] - info0["position"]
    assert np.linalg.norm(moved[:2]) < 1e-3
    assert 0.0 < info["velocity"][2] <= 0.06
    assert abs(_roll(info["quaternion"])) < 1e-3


def test_stonefish_thruster_is_quadratic_in_the_setpoint_and_falls_with_inflow():
    # Stonefish Thruster.cpp with the public Stonefish BlueROV2's specs (kT 0.167, 3250 rpm,
    # D 0.076 m): rho kT D^4 n^2 at zero inflow, 16.8 N at full setpoint, 3.4 N at 0.45.
    assert BLUEROV2_HEAVY.thruster_model == "stonefish"
    full, clip, reverse = thrust_curve(np.array([1.0, 0.45, -1.0]))
    n = 3250.0 / 60.0
    assert full == pytest.approx(1025.0 * 0.167 * 0.076 ** 4 * n * n, rel=1e-9)
    assert full == pytest.approx(16.76, abs=0.01) and clip == pytest.approx(3.393, abs=0.001)
    assert reverse == pytest.approx(-full)  # symmetric
    # One thruster at 0.45, the vehicle moving 0.3 m/s through the water along that thruster's
    # axis: 2 rho A (k1 w^2 + k2 w D n + k3 D^2 n^2), about half the static thrust.
    command = np.zeros(8)
    command[4] = 0.45  # V-FR pushes along body +z
    drive = ThrusterDrive(command, np.ones(8))
    static = drive.body_wrench([0.0] * 6)
    moving = drive.body_wrench([0.0, 0.0, 0.3, 0.0, 0.0, 0.0])
    d, n45 = 0.076, 0.45 * n
    expected = 2 * 1025.0 * math.pi * d * d / 4 * (-0.3 * 0.09 - 0.3 * 0.3 * d * n45 + 2 * 0.167 / math.pi * d * d * n45 ** 2)
    assert static[2] == pytest.approx(clip, rel=1e-9)
    assert moving[2] == pytest.approx(expected, rel=1e-9)
    assert 0.4 < moving[2] / static[2] < 0.55
    # Moving against the thrust raises it (negative inflow).
    assert drive.body_wrench([0.0, 0.0, -0.3, 0.0, 0.0, 0.0])[2] > static[2]


def test_thruster_model_option():
    t200 = thrust_curve(np.array([1.0, -1.0]), BLUEROV2_HEAVY_T200)
    assert t200 == pytest.approx([51.5, -40.2])
    assert ThrusterDrive(np.full(8, 0.3), np.ones(8), BLUEROV2_HEAVY_T200).body_wrench([0.5] * 6) == pytest.approx(
        thrust_wrench(np.full(8, 0.3), np.ones(8), BLUEROV2_HEAVY_T200).tolist())  # T200: no inflow effect
    from aquajepa.sim.vehicle import HORIZONTAL_WU2018_DAMPING, VON_BENZON_DAMPING

    assert (BLUEROV2_HEAVY.linear_damping, BLUEROV2_HEAVY.quadratic_damping) == HORIZONTAL_WU2018_DAMPING
    assert (P.linear_damping, P.quadratic_damping) == VON_BENZON_DAMPING
    with pytest.raises(ValueError, match="thruster_model"):
        VehicleParams(thruster_model="t300")


@pytest.mark.parametrize(("params", "expected"), [(BLUEROV2_HEAVY, 0.410), (BLUEROV2_HEAVY_T200, 0.490)],
                         ids=["stonefish+wu2018", "t200+von_benzon"])
def test_surge_speed_at_the_planner_clip(params, expected):
    # Surge pattern at the planner's 0.45 clip, 15 s from rest in still water.
    env = UnderwaterEnv(Scenario(layout="open_water", initial_pose=(0.0, 0.0, -2.5, 0.0)), params=params)
    env.reset(observe=False)
    command = 0.45 * wrench_to_command(np.array([1.0, 0, 0, 0, 0, 0]), params)
    for _ in range(150):
        env.step(command, observe=False)
    surge = (env.data.xmat[env.body].reshape(3, 3).T @ env.data.qvel[:3])[0]
    assert surge == pytest.approx(expected, abs=0.003)


@pytest.mark.parametrize("params", [BLUEROV2_HEAVY, BLUEROV2_HEAVY_T200], ids=["stonefish", "t200"])
def test_batched_forces_equal_the_scalar_forces_bit_for_bit(params):
    # The oracle's candidate worlds step together through Hydrodynamics.wrench_batch and a
    # ThrusterBank; each row must be exactly the scalar physics of that vehicle (random states,
    # commands with stopped thrusters, an all-zero command and vehicles at rest).
    rng = np.random.default_rng(7)
    count = 200
    commands = rng.uniform(-0.45, 0.45, (count, 8))
    commands[rng.uniform(size=(count, 8)) < 0.3] = 0.0
    commands[0] = 0.0
    efficiency = rng.uniform(0.82, 0.88, 8)
    quaternions = rng.normal(size=(count, 4))
    quaternions /= np.linalg.norm(quaternions, axis=1, keepdims=True)
    qvel = rng.normal(0.0, 0.3, (count, 6))
    qvel[:2] = 0.0
    current = [0.12, -0.07, 0.0]
    hydro = Hydrodynamics(params)
    force, torque = hydro.wrench_batch(qvel, rotation_entries(*quaternions.T), current, 0.02,
                                       ThrusterBank(commands, efficiency, params))
    for i in range(count):
        f, t = hydro.wrench(qvel[i], rotation_entries(*quaternions[i]), current, 0.02,
                            ThrusterDrive(commands[i], efficiency, params))
        assert force[i].tolist() == f and torque[i].tolist() == t, i
