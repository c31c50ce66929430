"""Seeded exploration policy of the data collector: varied thruster sequences that stay recoverable.

Commands are built as unit body wrenches (surge, sway, heave, roll, pitch, yaw) and mapped to the
8 thrusters by ``aquajepa.sim.vehicle.wrench_to_command``. An episode is a chain of segments;
each segment draws a primitive (one of surge, sway, heave, yaw, a mixture of two or three of
them, or neutral), a sign per axis, an amplitude and a temporal profile (hold, pulse or ramp),
so that the effect of different command sequences is learnable.

Safety uses PRIVILEGED state (simulator position, heading, the layout's obstacles and seabed):
this is acceptable here because it only shapes which data get recorded; no model ever sees it.
When the hull comes close to an obstacle, to the seabed or the surface, or strays far from its
start, a recovery wrench pointing back to safety is blended in, growing as the margin shrinks.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

AXES = {"surge": 0, "sway": 1, "heave": 2, "yaw": 5}  # indices into the 6-axis unit wrench
PRIMITIVES = ("surge", "sway", "heave", "yaw", "mixture", "neutral")
PROFILES = ("hold", "pulse", "ramp")


@dataclasses.dataclass(frozen=True)
class ExplorationConfig:
    """Knobs of the exploration policy (durations in s, distances in m, amplitudes unit wrench)."""

    amplitude_range: tuple[float, float] = (0.5, 1.0)     # per-episode action-amplitude scale
    segment_amplitude: tuple[float, float] = (0.2, 1.0)   # per-segment share of the episode scale
    segment_duration: tuple[float, float] = (0.5, 3.0)
    primitive_weights: tuple[float, ...] = (0.18, 0.14, 0.10, 0.14, 0.36, 0.08)  # PRIMITIVES order
    profile_weights: tuple[float, ...] = (0.4, 0.3, 0.3)  # PROFILES order
    heave_share: float = 0.6            # heave is scaled down: the vehicle has little vertical room
    safe_clearance: float = 1.5         # recovery starts below this hull-obstacle distance
    min_clearance: float = 0.6          # recovery fully overrides exploration at this distance
    min_altitude: float = 1.0           # above the seabed
    min_depth: float = 0.6              # below the surface
    leash_radius: float = 7.0           # horizontal distance from the start before steering home
    recovery_strength: float = 0.8      # unit-wrench magnitude of the recovery push

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class SafetyState:
    """Privileged state the policy's safety layer reads (world ENU, m, rad)."""

    position: np.ndarray           # (3,)
    yaw: float                     # heading, CCW from east
    clearance: float               # hull to nearest obstacle, m
    away_from_obstacle: np.ndarray  # (2,) unit horizontal vector from nearest obstacle to vehicle
    seabed_z: float
    home: np.ndarray               # (3,) start position


def segment_profile(profile: str, steps: int, rng: np.random.Generator) -> np.ndarray:
    """Per-step gain in [0, 1] of one segment: hold (1 throughout), pulse (1 then 0), ramp (up or down)."""
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    if profile == "hold":
        return np.ones(steps)
    if profile == "pulse":
        width = int(rng.integers(1, max(2, steps // 2 + 1)))
        return (np.arange(steps) < width).astype(float)
    if profile == "ramp":
        ramp = np.linspace(1.0 / steps, 1.0, steps)
        return ramp if rng.random() < 0.5 else ramp[::-1]
    raise ValueError(f"unknown profile {profile!r}; known: {PROFILES}")


def primitive_direction(primitive: str, rng: np.random.Generator, heave_share: float) -> np.ndarray:
    """Unit-wrench direction (6,) with max |entry| 1 (heave scaled by ``heave_share``)."""
    direction = np.zeros(6)
    if primitive == "neutral":
        return direction
    if primitive == "mixture":
        axes = rng.choice(list(AXES), size=int(rng.integers(2, 4)), replace=False)
        weights = rng.uniform(0.3, 1.0, len(axes))
    elif primitive in AXES:
        axes, weights = [primitive], np.ones(1)
    else:
        raise ValueError(f"unknown primitive {primitive!r}; known: {PRIMITIVES}")
    for axis, weight in zip(axes, weights, strict=True):
        direction[AXES[str(axis)]] = weight * rng.choice([-1.0, 1.0])
    direction /= np.abs(direction).max()
    direction[AXES["heave"]] *= heave_share
    return direction


class ExplorationPolicy:
    """Seeded exploratory commands with a privileged safety layer; one call of :meth:`act` per tick."""

    def __init__(self, seed: int, config: ExplorationConfig | None = None, dt: float = 0.1):
        self.config = config or ExplorationConfig()
        self.dt = dt
        self.rng = np.random.default_rng([int(seed), 11])
        lo, hi = self.config.amplitude_range
        self.amplitude = float(self.rng.uniform(lo, hi))
        self._queue: list[np.ndarray] = []
        self.last_segment: tuple[str, str] | None = None

    def _next_segment(self) -> None:
        cfg, rng = self.config, self.rng
        primitive = PRIMITIVES[int(rng.choice(len(PRIMITIVES), p=_normalized(cfg.primitive_weights)))]
        profile = PROFILES[int(rng.choice(len(PROFILES), p=_normalized(cfg.profile_weights)))]
        steps = max(1, int(round(rng.uniform(*cfg.segment_duration) / self.dt)))
        amplitude = self.amplitude * rng.uniform(*cfg.segment_amplitude)
        direction = primitive_direction(primitive, rng, cfg.heave_share)
        gains = segment_profile(profile, steps, rng)
        self._queue = [amplitude * g * direction for g in gains]
        self.last_segment = (primitive, profile)

    def exploratory_wrench(self) -> np.ndarray:
        """Next unit wrench (6,) of the current segment (a new segment starts when one ends)."""
        if not self._queue:
            self._next_segment()
        return self._queue.pop(0)

    def recovery(self, state: SafetyState) -> tuple[np.ndarray, float]:
        """Recovery wrench (6,) and blend weight in [0, 1] (0 = no danger, 1 = override)."""
        return recovery_wrench(state, self.config)

    def act(self, state: SafetyState) -> np.ndarray:
        """Thruster commands (8,) in [-1, 1] for this tick."""
        from aquajepa.sim.vehicle import wrench_to_command

        explore = self.exploratory_wrench()
        push, weight = self.recovery(state)
        wrench = np.clip((1.0 - weight) * explore + weight * push, -1.0, 1.0)
        return np.clip(wrench_to_command(wrench), -1.0, 1.0).astype(np.float32)


def recovery_wrench(state: SafetyState, config: ExplorationConfig) -> tuple[np.ndarray, float]:
    """Pure safety rule: world-frame push away from obstacles, seabed, surface and the leash edge,
    rotated into the body frame; weight rises linearly from 0 at the safe margin to 1 at the limit."""
    cfg = config
    push_world = np.zeros(3)
    weight = 0.0
    if state.clearance < cfg.safe_clearance:
        danger = (cfg.safe_clearance - state.clearance) / (cfg.safe_clearance - cfg.min_clearance)
        push_world[:2] += np.asarray(state.away_from_obstacle, float)
        weight = max(weight, min(1.0, danger))
    offset = np.asarray(state.home[:2], float) - np.asarray(state.position[:2], float)
    distance = float(np.linalg.norm(offset))
    if distance > cfg.leash_radius:
        push_world[:2] += offset / distance
        weight = max(weight, min(1.0, (distance - cfg.leash_radius) / 2.0))
    altitude = float(state.position[2]) - state.seabed_z
    depth = -float(state.position[2])
    if altitude < cfg.min_altitude + 0.5:
        push_world[2] += 1.0
        weight = max(weight, min(1.0, (cfg.min_altitude + 0.5 - altitude) / 0.5))
    elif depth < cfg.min_depth + 0.5:
        push_world[2] -= 1.0
        weight = max(weight, min(1.0, (cfg.min_depth + 0.5 - depth) / 0.5))
    if weight <= 0.0:
        return np.zeros(6), 0.0
    norm = float(np.linalg.norm(push_world))
    if norm > 0:
        push_world *= cfg.recovery_strength / norm
    c, s = math.cos(state.yaw), math.sin(state.yaw)
    wrench = np.zeros(6)
    wrench[0] = c * push_world[0] + s * push_world[1]    # surge: world -> body (small roll/pitch)
    wrench[1] = -s * push_world[0] + c * push_world[1]   # sway
    wrench[2] = push_world[2]
    return wrench, weight


def _normalized(weights: Sequence[float]) -> np.ndarray:
    w = np.asarray(weights, float)
    if (w < 0).any() or w.sum() <= 0:
        raise ValueError(f"weights must be non-negative with a positive sum, got {list(weights)}")
    return w / w.sum()
