"""Gymnasium environments: one vehicle (``UnderwaterEnv``) and N in lockstep (``BatchedUnderwaterEnv``)."""

from __future__ import annotations

import math
from dataclasses import replace

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from aquajepa.facts import ACTION_DIM, CONTROL_DT, MASK_FIELDS, PROPRIO_DIM
from aquajepa.sim.frames import rotation_entries
from aquajepa.sim.scenarios import Scenario
from aquajepa.sim.scene import Layout, build_layout, build_mjcf
from aquajepa.sim.sensors import (
    SEABED_REFLECTIVITY,
    Camera,
    Dvl,
    SensorConfig,
    Sonar,
    imu_measure,
    noise_rng,
    pressure_measure,
)
from aquajepa.sim.vehicle import BLUEROV2_HEAVY, Hydrodynamics, ThrusterBank, ThrusterDrive, VehicleParams
from aquajepa.sim.water import current_vector

CLEARANCE_HORIZON = 20.0  # m: clearances beyond this are reported as this value


def check_action(action, n: int | None = None) -> np.ndarray:
    """Validate thruster commands: shape (8,) or (n, 8), finite, within [-1, 1]."""
    a = np.asarray(action, dtype=float)
    expected = (ACTION_DIM,) if n is None else (n, ACTION_DIM)
    if a.shape != expected:
        raise ValueError(f"action: expected shape {expected}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("action: contains NaN or infinite values")
    if np.any(np.abs(a) > 1.0 + 1e-9):
        raise ValueError(f"action: thruster commands must lie in [-1, 1], got max |u| = {np.abs(a).max():.4g}")
    return np.clip(a, -1.0, 1.0)


class UnderwaterEnv(gym.Env):
    """A BlueROV2 Heavy in one scenario's world. One step = 0.1 s; action (8,) in [-1, 1].

    Observation: ``camera`` uint8 (H, W, 3), ``sonar`` float32 (beams, bins) in [0, 1],
    ``proprio`` float32 (15,) (order ``PROPRIO_FIELDS``), ``mask`` float32 (3,) (camera, sonar,
    proprio valid). ``info`` carries privileged odometry and metrics (see docs/interfaces.md).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scenario: Scenario, sensors: SensorConfig | None = None,
                 params: VehicleParams = BLUEROV2_HEAVY, render_mode: str | None = None,
                 layout: Layout | None = None) -> None:
        """``layout`` replaces the scenario's named layout with a custom one (the name is kept for ids)."""
        if not isinstance(scenario, Scenario):
            raise ValueError(f"scenario: expected an aquajepa.sim.Scenario, got {type(scenario).__name__}")
        self.scenario, self.sensors, self.params = scenario, sensors or SensorConfig(), params
        self.render_mode = render_mode
        layout = layout or build_layout(scenario.layout, scenario.seed)
        if scenario.initial_pose is not None:
            layout = replace(layout, start=tuple(float(v) for v in scenario.initial_pose))
        self.layout: Layout = layout
        xml = build_mjcf(layout, scenario.resolved_lighting, (self.sensors.image_height, self.sensors.image_width),
                         self.sensors.camera_fovy, params)
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.model.dof_armature[:] = params.simulated_added_mass
        self.data = mujoco.MjData(self.model)
        mujoco.mj_setConst(self.model, self.data)
        self.substeps = round(CONTROL_DT / self.model.opt.timestep)
        self.body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "rov")
        self.hull = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "hull")
        self.obstacle_geoms = [mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"obstacle{i}")
                               for i in range(len(layout.obstacles))]
        self._obstacle_set = frozenset(self.obstacle_geoms)
        reflectivity = np.full(self.model.ngeom, SEABED_REFLECTIVITY)
        for gid, ob in zip(self.obstacle_geoms, layout.obstacles, strict=True):
            reflectivity[gid] = ob.reflectivity
        self.current = current_vector(scenario.current_speed, scenario.current_heading)
        self._current = self.current.tolist()
        self.efficiency = np.asarray(scenario.thruster_efficiency)
        self.goal = np.asarray(layout.goal, dtype=float)
        self.hydro = Hydrodynamics(params)
        self.sonar = Sonar(self.model, self.sensors, reflectivity, self.body, params.sonar_position)
        self.dvl = Dvl(self.model, self.sensors, self.body, params.dvl_position)
        self._camera: Camera | None = None  # created on first use: physics-only runs need no GL
        h, w, s = self.sensors, self.sensors.image_width, self.sensors
        self.observation_space = spaces.Dict({
            "camera": spaces.Box(0, 255, (h.image_height, w, 3), np.uint8),
            "sonar": spaces.Box(0.0, 1.0, (s.sonar_beams, s.sonar_bins), np.float32),
            "proprio": spaces.Box(-np.inf, np.inf, (PROPRIO_DIM,), np.float32),
            "mask": spaces.Box(0.0, 1.0, (len(MASK_FIELDS),), np.float32),
        })
        self.action_space = spaces.Box(-1.0, 1.0, (ACTION_DIM,), np.float32)
        self.step_index = 0
        self._last_camera: np.ndarray | None = None

    # -- life cycle ---------------------------------------------------------------------------
    @property
    def camera(self) -> Camera:
        if self._camera is None:
            self._camera = Camera(self.model, self.sensors, self.scenario.jerlov, self.scenario.resolved_lighting)
        return self._camera

    @property
    def time(self) -> float:
        return self.step_index * CONTROL_DT

    def reset(self, *, seed: int | None = None, options: dict | None = None, observe: bool = True):
        """Place the vehicle at the start pose at rest. Randomness comes from the scenario's seed
        (``seed`` is accepted for the Gymnasium API and ignored: the scenario defines the world)."""
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        x, y, z, yaw = self.layout.start
        self.data.qpos[:7] = (x, y, z, math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        mujoco.mj_forward(self.model, self.data)
        self.step_index = 0
        self._prev_velocity = np.zeros(3)
        self._accel = np.zeros(3)
        self._obstacle_contact = self._seabed_contact = False
        return self._observe(observe), self._info()

    def step(self, action, observe: bool = True):
        """Advance 0.1 s holding ``action`` (8,) in [-1, 1]; camera and sonar only if ``observe``."""
        u = check_action(action)
        self._obstacle_contact, self._seabed_contact = self._integrate(self.drive(u))
        self.step_index += 1
        velocity = self.data.qvel[:3].copy()
        self._accel = (velocity - self._prev_velocity) / CONTROL_DT
        self._prev_velocity = velocity
        obs, info = self._observe(observe), self._info()
        truncated = self.time >= self.scenario.duration - 1e-9
        return obs, -info["distance_to_goal"], False, truncated, info

    def drive(self, command: np.ndarray) -> ThrusterDrive:
        """The thrusters driven by ``command`` (8,) with this scenario's efficiencies."""
        return ThrusterDrive(command, self.efficiency, self.params)

    def _integrate(self, drive: ThrusterDrive) -> tuple[bool, bool]:
        """Physics substeps at the model timestep with hydrodynamic forces; returns (obstacle
        contact, seabed contact) during the step. The thrust is evaluated every substep, since
        the Stonefish thruster model's thrust falls with the inflow (vehicle.ThrusterDrive)."""
        m, d, dt, body = self.model, self.data, self.model.opt.timestep, self.body
        obstacle = seabed = False
        for _ in range(self.substeps):
            qpos = d.qpos
            xmat = rotation_entries(qpos[3], qpos[4], qpos[5], qpos[6])
            force, torque = self.hydro.wrench(d.qvel, xmat, self._current, dt, drive)
            d.xfrc_applied[body, :3] = force
            d.xfrc_applied[body, 3:] = torque
            mujoco.mj_step(m, d)
            for i in range(d.ncon):
                contact = d.contact[i]
                if contact.geom1 in self._obstacle_set or contact.geom2 in self._obstacle_set:
                    obstacle = True
                else:
                    seabed = True  # the only other geoms: the hull and the seabed plane
        mujoco.mj_kinematics(m, d)
        return obstacle, seabed

    def integrate_copies(self, datas: list[mujoco.MjData], commands: np.ndarray) -> None:
        """One control step (0.1 s) of several copies of this world at once: ``datas[i]`` (MjData
        of this model, e.g. copies of ``self.data``) holds ``commands[i]`` (N, 8) with this
        scenario's efficiencies and current. Each copy ends exactly where ``_integrate`` would
        take it, bit for bit (the hydrodynamic and thruster forces of all copies are computed
        together, ``Hydrodynamics.wrench_batch``, one ``mj_step`` per copy); contacts are not
        reported. For the oracle's candidate rollouts; ``self.data`` is not touched unless listed."""
        m, dt, body = self.model, self.model.opt.timestep, self.body
        bank = ThrusterBank(commands, self.efficiency, self.params)
        for _ in range(self.substeps):
            quaternion = np.array([d.qpos[3:7] for d in datas])
            qvel = np.array([d.qvel[:6] for d in datas])
            xmat = rotation_entries(quaternion[:, 0], quaternion[:, 1], quaternion[:, 2], quaternion[:, 3])
            force, torque = self.hydro.wrench_batch(qvel, xmat, self._current, dt, bank)
            for d, f, t in zip(datas, force, torque, strict=True):
                d.xfrc_applied[body, :3] = f
                d.xfrc_applied[body, 3:] = t
                mujoco.mj_step(m, d)
        for d in datas:
            mujoco.mj_kinematics(m, d)

    # -- sensing ------------------------------------------------------------------------------
    def _observe(self, observe: bool) -> dict[str, np.ndarray]:
        seed, k, d = self.scenario.seed, self.step_index, self.data
        rot = d.xmat[self.body].reshape(3, 3)
        angular = d.qvel[3:6].copy()
        quat = d.qpos[3:7].copy()
        gyro, accel, q = imu_measure(rot, quat, angular, self._accel, self.sensors, noise_rng(seed, k, "imu"))
        dvl_v, altitude, self._dvl_valid = self.dvl.measure(
            d, d.qvel[:3], angular, self.scenario.dvl_lost(self.time), noise_rng(seed, k, "dvl"))
        pressure = pressure_measure(-float(d.xpos[self.body][2]), self.params.water_density, self.sensors,
                                    noise_rng(seed, k, "pressure"))
        proprio = np.concatenate([dvl_v, gyro, accel, q, [pressure, altitude]]).astype(np.float32)
        obs = {"proprio": proprio, "mask": np.ones(len(MASK_FIELDS), dtype=np.float32)}
        if observe:
            obs["camera"] = self.camera.observe(d, noise_rng(seed, k, "camera"))
            obs["sonar"] = self.sonar.observe(d, noise_rng(seed, k, "sonar"))
            self._last_camera = obs["camera"]
        return obs

    def min_clearance(self) -> float:
        """Shortest distance (m) from the hull to any obstacle; negative when penetrating."""
        best = CLEARANCE_HORIZON
        for gid in self.obstacle_geoms:
            best = min(best, mujoco.mj_geomDistance(self.model, self.data, self.hull, gid, CLEARANCE_HORIZON, None))
        return float(best)

    def _info(self) -> dict:
        d, t = self.data, self.time
        position = d.qpos[:3].copy()
        return {
            "time": t, "step": self.step_index,
            "stamps": {name: t for name in ("camera", "sonar", "imu", "dvl", "pressure")},
            "position": position, "quaternion": d.qpos[3:7].copy(), "velocity": d.qvel[:3].copy(),
            "angular_velocity": d.qvel[3:6].copy(), "goal": self.goal.copy(),
            "distance_to_goal": float(np.linalg.norm(self.goal - position)),
            "min_clearance": self.min_clearance(),
            # collision: any contact (as the data schema records it); obstacle and seabed apart.
            "collision": bool(self._obstacle_contact or self._seabed_contact),
            "obstacle_contact": bool(self._obstacle_contact), "seabed_contact": bool(self._seabed_contact),
            "dvl_valid": bool(self._dvl_valid),
        }

    def render(self):
        return self._last_camera

    def close(self) -> None:
        if self._camera is not None:
            self._camera.close()
            self._camera = None


def stack_dicts(items: list[dict]) -> dict:
    """Stack a list of (nested) dicts of arrays/scalars along a new leading axis."""
    out = {}
    for key, value in items[0].items():
        values = [item[key] for item in items]
        out[key] = stack_dicts(values) if isinstance(value, dict) else np.stack(values)
    return out


class BatchedUnderwaterEnv:
    """N environments stepped in lockstep; observations, rewards and infos stacked on axis 0.

    Each environment keeps its own world (scenarios differ in obstacles), so physics runs per
    environment; the batch exists so that a model can score all N observations in one call.
    """

    def __init__(self, scenarios: list[Scenario], sensors: SensorConfig | None = None,
                 params: VehicleParams = BLUEROV2_HEAVY) -> None:
        if not scenarios:
            raise ValueError("scenarios: need at least one scenario")
        self.envs = [UnderwaterEnv(s, sensors, params) for s in scenarios]
        self.scenarios = list(scenarios)

    def __len__(self) -> int:
        return len(self.envs)

    def reset(self, observe: bool = True):
        results = [env.reset(observe=observe) for env in self.envs]
        return stack_dicts([r[0] for r in results]), stack_dicts([r[1] for r in results])

    def step(self, actions, observe: bool = True):
        """``actions`` (N, 8) in [-1, 1]. Returns stacked (obs, reward, terminated, truncated, info)."""
        a = check_action(actions, len(self.envs))
        results = [env.step(a[i], observe=observe) for i, env in enumerate(self.envs)]
        obs, reward, terminated, truncated, info = zip(*results, strict=True)
        return (stack_dicts(list(obs)), np.asarray(reward), np.asarray(terminated), np.asarray(truncated),
                stack_dicts(list(info)))

    def close(self) -> None:
        for env in self.envs:
            env.close()
