"""BlueROV2 Heavy: every vehicle parameter in one place, the thruster model and allocation.

Frames: body FLU (x forward, y left, z up), world ENU (z up, surface at z = 0).

Sources
- Rigid body, added mass, damping, volume: von Benzon et al. 2022, "An Open-Source Benchmark
  Simulator: Control of a BlueROV2 Underwater Robot", J. Mar. Sci. Eng. 10:1898, Table A1.
- Thruster positions: same source (arm lengths); vectored horizontal thrusters at 45 degrees.
- Thrusters, two documented models (``VehicleParams.thruster_model``):
  ``"stonefish"`` (default: the paper's simulated vehicle) is Stonefish's ``Thruster::Update``
  (GitHub patrykcieslak/stonefish, Library/src/actuators/Thruster.cpp): the command is a
  rotor-speed setpoint (n = u x max_rpm / 60 rev/s), thrust 2 rho A (k1 w^2 + k2 w D n +
  k3 D^2 n^2) with A = pi D^2 / 4, k1 = k2 = -0.3, k3 = 2 kT / pi and w the inflow (thruster
  velocity through the water along its axis), with the public Stonefish BlueROV2's thruster
  specs (GitHub bvibhav/stonefish_bluerov2, scenarios/bluerov2.scn: kT 0.167, max_rpm 3250,
  D 0.076 m): 16.8 N at full setpoint and zero inflow, 3.4 N at 0.45. ``"t200"`` is the
  thruster as sold: Blue Robotics T200 data at 16 V (about 51.5 N forward, 40.2 N reverse).
- Hull size: BlueROV2 Heavy 457 x 575 x 254 mm (Blue Robotics).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

G = 9.81  # m/s^2

# Thruster order used everywhere (command index -> thruster).
THRUSTER_NAMES: tuple[str, ...] = ("H-FR", "H-FL", "H-RR", "H-RL", "V-FR", "V-FL", "V-RR", "V-RL")
HORIZONTAL = (0, 1, 2, 3)
# Damping sets (linear (6,), quadratic (6,)), N s/m, N s^2/m^2 (N m s/rad, N m s^2/rad^2).
# von Benzon et al. 2022, Table A1 (BlueROV2 Heavy).
VON_BENZON_DAMPING = ((13.7, 0.0, 33.0, 0.0, 0.8, 0.0), (141.0, 217.0, 190.0, 1.19, 0.47, 1.50))
# Wu 2018 (Flinders University thesis, BlueROV2 identification) in the horizontal plane: surge
# and sway (linear 4.03, 6.22; quadratic 18.18, 21.66). Heave and rotations stay von Benzon's:
# Wu's lighter heave (5.18, 36.99) would let the +2.3 N net buoyancy lift the idle vehicle at
# 0.19 m/s instead of 0.053 m/s, a change no calibration lever asks for.
HORIZONTAL_WU2018_DAMPING = ((4.03, 6.22, 33.0, 0.0, 0.8, 0.0), (18.18, 21.66, 190.0, 1.19, 0.47, 1.50))
THRUSTER_MODELS = ("stonefish", "t200")
# Stonefish Thruster.cpp: thrust coefficient's dependence on the advance ratio.
STONEFISH_K1 = -0.3
STONEFISH_K2 = -0.3
VERTICAL = (4, 5, 6, 7)


@dataclass(frozen=True)
class VehicleParams:
    """Physical parameters of the vehicle (SI units, body frame FLU)."""

    mass: float = 13.5  # kg
    inertia: tuple[float, float, float] = (0.26, 0.23, 0.37)  # kg m^2 about x, y, z
    displaced_volume: float = 0.0134  # m^3
    water_density: float = 1025.0  # kg/m^3, sea water: buoyancy 134.7 N vs weight 132.4 N (+2.3 N)
    center_of_buoyancy: tuple[float, float, float] = (0.0, 0.0, 0.01)  # m above the CoG
    # Added mass (X_udot, Y_vdot, Z_wdot, K_pdot, M_qdot, N_rdot), kg and kg m^2.
    added_mass: tuple[float, ...] = (6.36, 7.12, 18.68, 0.189, 0.135, 0.222)
    # Linear damping (X_u, Y_v, Z_w, K_p, M_q, N_r), N s/m and N m s/rad, and quadratic damping
    # (X_u|u|, ...), N s^2/m^2 and N m s^2/rad^2: Wu 2018's surge and sway terms, von Benzon's
    # heave and rotations (HORIZONTAL_WU2018_DAMPING; docs/benchmark-calibration.md says why).
    linear_damping: tuple[float, ...] = (4.03, 6.22, 33.0, 0.0, 0.8, 0.0)
    quadratic_damping: tuple[float, ...] = (18.18, 21.66, 190.0, 1.19, 0.47, 1.50)
    hull_half_size: tuple[float, float, float] = (0.2285, 0.2875, 0.127)  # m
    # "stonefish" (the paper's simulated thruster, inflow-dependent) or "t200" (as sold); see the
    # module docstring and docs/benchmark-calibration.md.
    thruster_model: str = "stonefish"
    propeller_diameter: float = 0.076  # m, Stonefish BlueROV2 scenario
    thrust_coefficient: float = 0.167  # kT, same
    max_rpm: float = 3250.0  # rotor speed at setpoint 1, same
    # T200 curve (thruster_model "t200").
    max_forward_thrust: float = 51.5  # N per thruster at u = +1
    max_reverse_thrust: float = 40.2  # N per thruster at u = -1
    thrust_deadband: float = 0.02  # |u| below this gives no thrust (ESC deadband)
    thrust_linear_fraction: float = 0.35  # T200-like curve: share of the linear term (rest quadratic)
    # Published arms are (0.156, 0.111, 0.085) m. We mount the horizontal thrusters at the CoG
    # height (z arm 0): with raw 8-thruster commands and no ArduSub attitude stabilizer in the
    # loop, a 0.085 m arm gives ~12 N m of pitch moment at full surge against at most 1.35 N m of
    # righting moment (0.01 m metacentric height), and the vehicle would flip.
    horizontal_arm: tuple[float, float, float] = (0.156, 0.111, 0.0)  # m (x, y, z) magnitudes
    vertical_arm: tuple[float, float, float] = (0.12, 0.218, 0.0)  # m
    # Stonefish-like sensor mounts (body frame).
    camera_position: tuple[float, float, float] = (0.21, 0.0, 0.02)
    sonar_position: tuple[float, float, float] = (0.22, 0.0, -0.06)
    dvl_position: tuple[float, float, float] = (-0.05, 0.0, -0.12)
    extra: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.thruster_model not in THRUSTER_MODELS:
            raise ValueError(f"thruster_model: must be one of {THRUSTER_MODELS}, got {self.thruster_model!r}")

    @property
    def weight(self) -> float:
        """Gravity force, N."""
        return self.mass * G

    @property
    def buoyancy(self) -> float:
        """Buoyancy force when fully submerged, N."""
        return self.water_density * G * self.displaced_volume

    @property
    def simulated_added_mass(self) -> tuple[float, ...]:
        """Added mass as MuJoCo armature: the free joint's translational dofs are world axes, so
        surge and sway share their mean (6.74 kg, within 6 % of either); heave and the rotations
        are exact (the vehicle stays near level)."""
        xy = 0.5 * (self.added_mass[0] + self.added_mass[1])
        return (xy, xy, *self.added_mass[2:])

    @property
    def effective_inertia(self) -> np.ndarray:
        """(6,) rigid body plus simulated added mass per axis: kg for x, y, z; kg m^2 for roll, pitch, yaw."""
        rigid = np.array([self.mass] * 3 + list(self.inertia))
        return rigid + np.asarray(self.simulated_added_mass)


BLUEROV2_HEAVY = VehicleParams()
# The vehicle with the T200 thrusters as sold (the curve this package used before the calibration).
BLUEROV2_HEAVY_T200 = VehicleParams(thruster_model="t200", linear_damping=VON_BENZON_DAMPING[0],
                                    quadratic_damping=VON_BENZON_DAMPING[1])


def thruster_geometry(params: VehicleParams = BLUEROV2_HEAVY) -> tuple[np.ndarray, np.ndarray]:
    """Thruster positions (8, 3) m and unit thrust directions (8, 3), body frame.

    Horizontal thrusters are vectored at 45 degrees so that surge, sway and yaw are all
    reachable; vertical thrusters push along +z for a positive command.
    """
    hx, hy, hz = params.horizontal_arm
    vx, vy, vz = params.vertical_arm
    c = 1.0 / math.sqrt(2.0)
    positions = np.array([
        [hx, -hy, hz], [hx, hy, hz], [-hx, -hy, hz], [-hx, hy, hz],
        [vx, -vy, vz], [vx, vy, vz], [-vx, -vy, vz], [-vx, vy, vz],
    ])
    directions = np.array([
        [c, c, 0], [c, -c, 0], [c, -c, 0], [c, c, 0],
        [0, 0, 1], [0, 0, 1], [0, 0, 1], [0, 0, 1],
    ], dtype=float)
    return positions, directions


def allocation_matrix(params: VehicleParams = BLUEROV2_HEAVY) -> np.ndarray:
    """(6, 8) body wrench (Fx, Fy, Fz, Mx, My, Mz) per newton of thrust of each thruster.

    Rows follow the body axes surge, sway, heave, roll, pitch, yaw.
    """
    positions, directions = thruster_geometry(params)
    moments = np.cross(positions, directions)
    return np.concatenate([directions.T, moments.T], axis=0)


def thrust_curve(command: np.ndarray, params: VehicleParams = BLUEROV2_HEAVY) -> np.ndarray:
    """Thrust in N for normalized commands in [-1, 1] (any shape) at zero inflow.

    Stonefish model: ``rho kT D^4 n |n|`` with ``n = u max_rpm / 60`` (the inflow terms vanish).
    T200 model: asymmetric T200-like curve.

    ``T(u) = T_max,sign * (a s + (1 - a) s^2)`` with ``s = (|u| - deadband) / (1 - deadband)``,
    ``T_max,+ = 51.5 N``, ``T_max,- = 40.2 N``; monotonic and continuous, zero inside the deadband.
    """
    u = np.asarray(command, dtype=float)
    if params.thruster_model == "stonefish":
        n = u * params.max_rpm / 60.0
        return params.water_density * params.thrust_coefficient * params.propeller_diameter ** 4 * n * np.abs(n)
    s = np.clip((np.abs(u) - params.thrust_deadband) / (1.0 - params.thrust_deadband), 0.0, 1.0)
    a = params.thrust_linear_fraction
    shape = a * s + (1.0 - a) * s * s
    return np.where(u >= 0.0, params.max_forward_thrust, -params.max_reverse_thrust) * shape


def wrench_to_command(wrench: np.ndarray, params: VehicleParams = BLUEROV2_HEAVY) -> np.ndarray:
    """Map unit body wrenches to thruster commands through the allocation pseudo-inverse.

    ``wrench`` (..., 6) in [-1, 1] per axis (surge, sway, heave, roll, pitch, yaw), where 1 means
    the largest value of that axis reachable with every command in [-1, 1]. Returns (..., 8)
    commands in [-1, 1]; a single axis at 1 gives a command vector whose largest entry is 1.
    Linear in the wrench (the curve's nonlinearity is left to the learned models), so mixtures
    are sums of their axes, rescaled only if a command would leave [-1, 1].
    """
    w = np.asarray(wrench, dtype=float)
    pinv = np.linalg.pinv(allocation_matrix(params))  # (8, 6)
    # Scale each axis so that the unit axis command saturates exactly one thruster.
    per_axis = np.abs(pinv).max(axis=0)  # (6,)
    per_axis[per_axis < 1e-12] = 1.0
    u = (w / per_axis) @ pinv.T
    peak = np.max(np.abs(u), axis=-1, keepdims=True)
    return u / np.maximum(peak, 1.0)


def thrust_wrench(command: np.ndarray, efficiency: np.ndarray, params: VehicleParams = BLUEROV2_HEAVY) -> np.ndarray:
    """Body wrench (6,) N and N m produced by commands (8,) with per-thruster efficiency (8,), at zero inflow."""
    return allocation_matrix(params) @ (thrust_curve(command, params) * np.asarray(efficiency))


class ThrusterDrive:
    """The eight thrusters held at one command for a control step: body wrench per physics substep.

    T200 model: a constant wrench (``thrust_wrench``). Stonefish model: the thrust of thruster i
    falls with its inflow ``w_i``, the velocity of its mount through the water along its axis.
    ``w_i = a_i . nu`` with ``a_i`` the allocation column of thruster i (``d_i`` and ``r_i x d_i``)
    and ``nu`` the body velocity relative to the water (6): the same column that maps its thrust
    into the body wrench. The rotor is taken at its setpoint speed (Stonefish tracks it with a PI
    loop; its lag is not modelled, docs/benchmark-calibration.md). Pure Python floats: called
    5 times per 10 Hz step, like ``Hydrodynamics.wrench``.
    """

    def __init__(self, command: np.ndarray, efficiency: np.ndarray, params: VehicleParams = BLUEROV2_HEAVY) -> None:
        self.inflow_dependent = params.thruster_model == "stonefish"
        if not self.inflow_dependent:
            self.fixed = thrust_wrench(command, efficiency, params).tolist()
            return
        d = params.propeller_diameter
        area = math.pi * d * d / 4.0
        k3 = 2.0 * params.thrust_coefficient / math.pi
        # Per running thruster: its allocation column as (axis, value) pairs without the zeros
        # (3 of 6 for this geometry) and (2 rho A eff, k2 D n, k3 D^2 n^2, sign of n). A stopped
        # rotor gives no thrust (Stonefish would add -0.3 w^2 of propeller drag; not modelled).
        self.running = []
        for column, u, eff in zip(allocation_matrix(params).T.tolist(), np.asarray(command, dtype=float).tolist(),
                                  np.asarray(efficiency, dtype=float).tolist(), strict=True):
            n = u * params.max_rpm / 60.0
            if n == 0.0:
                continue
            sparse = tuple((j, a) for j, a in enumerate(column) if abs(a) > 1e-12)
            self.running.append((sparse, 2.0 * params.water_density * area * eff, STONEFISH_K2 * d * n,
                                 k3 * d * d * n * n, 1.0 if n >= 0.0 else -1.0))

    def body_wrench(self, nu) -> list[float]:
        """(6,) N and N m for the body velocity relative to the water ``nu`` (6: linear, angular)."""
        if not self.inflow_dependent:
            return self.fixed
        out = [0.0] * 6
        for sparse, scale, k2dn, k3d2n2, sign in self.running:
            w = 0.0
            for j, a in sparse:
                w += a * nu[j]
            thrust = sign * scale * (STONEFISH_K1 * w * w + k2dn * w + k3d2n2)
            for j, a in sparse:
                out[j] += thrust * a
        return out


class ThrusterBank:
    """:class:`ThrusterDrive` for N commands at once (N copies of one world, e.g. the oracle's
    candidate rollouts): ``body_wrench(nu (N, 6)) -> (N, 6)`` equals ``ThrusterDrive(commands[i],
    efficiency, params).body_wrench(nu[i])`` bit for bit (same operations in the same order,
    elementwise; the allocation entries the scalar drive skips are exact zeros here).
    ``tests/sim/test_dynamics.py`` checks the equality."""

    def __init__(self, commands: np.ndarray, efficiency: np.ndarray, params: VehicleParams = BLUEROV2_HEAVY) -> None:
        commands = np.asarray(commands, dtype=float)
        self.inflow_dependent = params.thruster_model == "stonefish"
        if not self.inflow_dependent:
            self.fixed = np.array([thrust_wrench(c, efficiency, params) for c in commands]).reshape(-1, 6)
            return
        d = params.propeller_diameter
        area = math.pi * d * d / 4.0
        k3 = 2.0 * params.thrust_coefficient / math.pi
        allocation = allocation_matrix(params)  # (6, 8)
        # (8, 6): thruster i's allocation column, with the entries ThrusterDrive drops set to 0.
        self.columns = np.where(np.abs(allocation) > 1e-12, allocation, 0.0).T.copy()
        n = commands * params.max_rpm / 60.0  # (N, 8) rev/s
        self.running = n != 0.0
        self.scale = 2.0 * params.water_density * area * np.asarray(efficiency, dtype=float)  # (8,)
        self.k2dn = STONEFISH_K2 * d * n
        self.k3d2n2 = k3 * d * d * n * n
        self.sign = np.where(n >= 0.0, 1.0, -1.0)

    def body_wrench(self, nu: np.ndarray) -> np.ndarray:
        """(N, 6) N and N m for the body velocities relative to the water ``nu`` (N, 6)."""
        if not self.inflow_dependent:
            return self.fixed
        w = np.zeros((len(nu), 8))
        for j in range(6):  # w_i = sum_j a_ij nu_j, in ThrusterDrive's order
            w += self.columns[:, j] * nu[:, j:j + 1]
        thrust = self.sign * self.scale * (STONEFISH_K1 * w * w + self.k2dn * w + self.k3d2n2)
        thrust = np.where(self.running, thrust, 0.0)  # a stopped rotor gives no thrust
        out = np.zeros((len(nu), 6))
        for i in range(8):
            out += thrust[:, i:i + 1] * self.columns[i]
        return out


class Hydrodynamics:
    """Fossen's 6-DOF marine forces applied to a MuJoCo free body every physics step.

    Per body axis ``m dnu/dt = tau - c nu`` with the damping coefficient
    ``c = D_lin + D_quad |nu|`` (velocity relative to the water) and the forced term ``tau`` =
    thrust plus the restoring wrench g(eta): net buoyancy ``B - W`` along world up and the
    buoyancy moment about the CoG (the righting moment), both in the body frame. Over one physics
    step the coefficient and the forced term are frozen and the equation is solved exactly,
    ``nu(dt) = nu_inf + (nu - nu_inf) exp(-x)`` with ``nu_inf = tau / c`` and ``x = c dt / m``:
    the applied force is ``(tau - c nu) (1 - exp(-x)) / x``. An explicit force would misstate
    the surge time constant at 50 Hz (0.07 s at full speed; 63 % rise from rest in 0.10 s), and
    exponential decay of the velocity alone with the thrust added explicitly leaves the damping
    3-4 % weak at speed (terminal speed too high); this form keeps both the rise and the steady
    state ``tau = c nu`` exact (docs/simulator.md lists the terminal speeds). MuJoCo
    applies gravity itself, so the weight is added back to the world force. Added mass is the
    joint armature; its Coriolis terms are neglected (small at <= 1 m/s). Pure Python floats:
    this runs 5x per 10 Hz step for every vehicle and numpy's per-call cost would dominate.
    """

    def __init__(self, params: VehicleParams = BLUEROV2_HEAVY) -> None:
        self.params = params
        self.mass = [float(v) for v in params.effective_inertia]
        self.lin = [float(v) for v in params.linear_damping]
        self.quad = [float(v) for v in params.quadratic_damping]
        self.buoyancy = params.buoyancy
        self.weight = params.weight
        self.net_buoyancy = params.buoyancy - params.weight  # N, +2.3 for the default vehicle
        # B r_cb: the buoyancy moment about the CoG is (B r_cb) x (world up in the body frame).
        self.buoyancy_arm = [params.buoyancy * float(v) for v in params.center_of_buoyancy]
        # The same coefficients as arrays (6,), for wrench_batch.
        self._mass, self._lin, self._quad = (np.array(v) for v in (self.mass, self.lin, self.quad))

    def wrench(self, qvel, xmat, current, dt: float, thrust_body) -> tuple[list[float], list[float]]:
        """World force and torque (each 3 floats) on the body at its CoM.

        ``qvel`` free-joint velocity (world linear, body angular), ``xmat`` body rotation
        (9, row-major, body to world), ``current`` world water velocity (3), ``thrust_body``: a
        :class:`ThrusterDrive` (evaluated at this substep's velocity through the water) or a
        fixed body wrench (6 floats).
        """
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = xmat
        vx, vy, vz = qvel[0] - current[0], qvel[1] - current[1], qvel[2] - current[2]
        nu = (r00 * vx + r10 * vy + r20 * vz, r01 * vx + r11 * vy + r21 * vz,
              r02 * vx + r12 * vy + r22 * vz, qvel[3], qvel[4], qvel[5])
        if isinstance(thrust_body, ThrusterDrive):
            thrust_body = thrust_body.body_wrench(nu)
        # Restoring wrench g(eta) in the body frame: world up seen from the body is R's last row.
        net = self.net_buoyancy
        bx, by, bz = self.buoyancy_arm
        restoring = (net * r20, net * r21, net * r22,
                     by * r22 - bz * r21, bz * r20 - bx * r22, bx * r21 - by * r20)
        tau = [0.0] * 6
        for i in range(6):
            m, v = self.mass[i], nu[i]
            c = self.lin[i] + self.quad[i] * abs(v)
            x = c * dt / m
            # (1 - e^-x) / x -> 1 as x -> 0 (no damping: the plain forced step).
            tau[i] = (thrust_body[i] + restoring[i] - c * v) * (-math.expm1(-x) / x if x > 0.0 else 1.0)
        fx, fy, fz = (r00 * tau[0] + r01 * tau[1] + r02 * tau[2], r10 * tau[0] + r11 * tau[1] + r12 * tau[2],
                      r20 * tau[0] + r21 * tau[1] + r22 * tau[2] + self.weight)
        mx = r00 * tau[3] + r01 * tau[4] + r02 * tau[5]
        my = r10 * tau[3] + r11 * tau[4] + r12 * tau[5]
        mz = r20 * tau[3] + r21 * tau[4] + r22 * tau[5]
        return [fx, fy, fz], [mx, my, mz]

    def wrench_batch(self, qvel: np.ndarray, xmat, current, dt: float, thrust_body) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`wrench` for N copies of the vehicle at once: ``qvel`` (N, 6), ``xmat`` nine (N,)
        arrays (row-major body-to-world entries, as ``frames.rotation_entries`` of arrays gives),
        ``thrust_body`` a :class:`ThrusterBank` or fixed body wrenches (N, 6) -> world force (N, 3)
        and torque (N, 3). Row i equals ``wrench`` of vehicle i bit for bit: the same elementwise
        operations in the same order (``math.expm1``, as the scalar form, not numpy's SIMD one,
        which differs in the last bit); ``tests/sim/test_dynamics.py`` checks it."""
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = xmat
        vx, vy, vz = qvel[:, 0] - current[0], qvel[:, 1] - current[1], qvel[:, 2] - current[2]
        nu = np.stack([r00 * vx + r10 * vy + r20 * vz, r01 * vx + r11 * vy + r21 * vz,
                       r02 * vx + r12 * vy + r22 * vz, qvel[:, 3], qvel[:, 4], qvel[:, 5]], axis=1)
        if isinstance(thrust_body, ThrusterBank):
            thrust_body = thrust_body.body_wrench(nu)
        net = self.net_buoyancy
        bx, by, bz = self.buoyancy_arm
        restoring = np.stack([net * r20, net * r21, net * r22,
                              by * r22 - bz * r21, bz * r20 - bx * r22, bx * r21 - by * r20], axis=1)
        c = self._lin + self._quad * np.abs(nu)
        x = c * dt / self._mass
        decay = np.fromiter(map(math.expm1, (-x).ravel().tolist()), dtype=float, count=x.size).reshape(x.shape)
        with np.errstate(invalid="ignore", divide="ignore"):
            factor = np.where(x > 0.0, -decay / x, 1.0)
        tau = (thrust_body + restoring - c * nu) * factor
        t0, t1, t2, t3, t4, t5 = tau.T
        force = np.stack([r00 * t0 + r01 * t1 + r02 * t2, r10 * t0 + r11 * t1 + r12 * t2,
                          r20 * t0 + r21 * t1 + r22 * t2 + self.weight], axis=1)
        torque = np.stack([r00 * t3 + r01 * t4 + r02 * t5, r10 * t3 + r11 * t4 + r12 * t5,
                           r20 * t3 + r21 * t4 + r22 * t5], axis=1)
        return force, torque
