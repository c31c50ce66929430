"""Scenario specification, the paper's 120-scenario factorial design and training randomization."""

from __future__ import annotations

import hashlib
import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from aquajepa.facts import JERLOV_LEVELS, REGIMES
from aquajepa.sim.scene import EVALUATION_LAYOUTS, TRAINING_LAYOUTS, build_layout, check_layout_name
from aquajepa.sim.water import check_jerlov

NOMINAL_CURRENT = 0.08  # m/s
SHIFTED_CURRENT = 0.18  # m/s
SHIFTED_EFFICIENCY = (0.82, 0.88)  # horizontal thrusters, uniform per thruster
EVALUATION_DURATION = 55.0  # s
DVL_LOSS_WINDOWS: tuple[tuple[float, float], ...] = ((10.0, 15.0), (25.0, 30.0), (40.0, 45.0))
TRAINING_MAX_CURRENT = 0.12  # m/s: keeps the 0.18 m/s shift out of training data
# Start-pose offset of a factorial scenario, relative to its layout's nominal start and drawn
# uniformly per scenario: along / across the straight start-goal route (m) and yaw (rad, from
# the layout's start heading, which faces the goal). Small enough that the hull starts >= 1 m
# clear of every obstacle (1.09 m at worst over the 120) and the goal 7.2-8.9 m away (the
# layouts' 7.7-8.4 m +-0.5 m); large enough that replicates meet the obstacles at different
# lateral offsets and headings.
START_OFFSET_ALONG = 0.5  # m
START_OFFSET_ACROSS = 0.5  # m
START_YAW_OFFSET = math.pi / 6  # rad
# Calibration lever 4 (docs/benchmark-calibration.md): the start offset keeps the straight route
# at least as clear of the obstacles as the layout's designed route, less this slack (m).
ROUTE_CLEARANCE_RULE = True
ROUTE_CLEARANCE_SLACK = 0.05


@dataclass(frozen=True)
class Lighting:
    """Scene lighting: ``ambient`` and ``sun`` intensities in [0, 1], sun direction (rad), and the
    vehicle lamp intensity in [0, 1]."""

    ambient: float = 0.25
    sun: float = 0.5
    sun_azimuth: float = 0.6
    sun_elevation: float = 1.2
    lamp: float = 0.6

    @staticmethod
    def from_seed(seed: int) -> Lighting:
        rng = np.random.default_rng([int(seed), 11])
        return Lighting(ambient=float(rng.uniform(0.25, 0.45)), sun=float(rng.uniform(0.3, 0.7)),
                        sun_azimuth=float(rng.uniform(-math.pi, math.pi)),
                        sun_elevation=float(rng.uniform(0.9, 1.45)), lamp=float(rng.uniform(0.4, 0.9)))


def _stable_seed(text: str) -> int:
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little")


@dataclass(frozen=True)
class Scenario:
    """Everything that defines one episode's world. The same scenario builds the same world.

    ``current_heading`` is the direction the water flows towards (rad, CCW from east);
    ``thruster_efficiency`` multiplies each thruster's thrust (8, order of ``vehicle.THRUSTER_NAMES``);
    ``initial_pose`` (x, y, z, yaw) overrides the layout's start; ``dvl_loss_windows`` are
    [start, end) in s where the DVL reports no lock.
    """

    layout: str
    jerlov: float = 0.10
    current_speed: float = 0.0
    current_heading: float = 0.0
    thruster_efficiency: tuple[float, ...] = (1.0,) * 8
    initial_pose: tuple[float, float, float, float] | None = None
    lighting: Lighting | None = None
    seed: int = 0
    duration: float = 30.0
    dvl_loss_windows: tuple[tuple[float, float], ...] = ()
    scenario_id: str = field(default="")

    def __post_init__(self) -> None:
        check_layout_name(self.layout)
        object.__setattr__(self, "jerlov", check_jerlov(self.jerlov))
        object.__setattr__(self, "current_speed", _check_finite_range("current_speed", self.current_speed, 0.0, 2.0))
        object.__setattr__(self, "current_heading",
                           _check_finite_range("current_heading", self.current_heading, -1e3, 1e3))
        if len(self.thruster_efficiency) != 8:
            raise ValueError(f"thruster_efficiency: needs 8 values, got {len(self.thruster_efficiency)}")
        for i, e in enumerate(self.thruster_efficiency):
            _check_finite_range(f"thruster_efficiency[{i}]", e, 0.0, 1.5)
        if self.initial_pose is not None:
            if len(self.initial_pose) != 4 or not all(math.isfinite(float(v)) for v in self.initial_pose):
                raise ValueError(f"initial_pose: needs 4 finite values (x, y, z, yaw), got {self.initial_pose!r}")
            if self.initial_pose[2] >= 0.0:
                raise ValueError(f"initial_pose: z must be below the surface (< 0), got {self.initial_pose[2]}")
        duration = _check_finite_range("duration", self.duration, -math.inf, math.inf)
        if duration <= 0:
            raise ValueError(f"duration: must be a positive number of seconds, got {self.duration!r}")
        object.__setattr__(self, "duration", duration)
        object.__setattr__(self, "seed", int(self.seed))
        for i, window in enumerate(self.dvl_loss_windows):
            if len(window) != 2 or not (0.0 <= window[0] < window[1]):
                raise ValueError(f"dvl_loss_windows[{i}]: needs (start, end) with 0 <= start < end, got {window!r}")
        if not self.scenario_id:
            object.__setattr__(self, "scenario_id", f"{self.layout}/j{self.jerlov:.2f}/s{self.seed}")
        object.__setattr__(self, "thruster_efficiency", tuple(float(e) for e in self.thruster_efficiency))
        object.__setattr__(self, "dvl_loss_windows", tuple((float(a), float(b)) for a, b in self.dvl_loss_windows))

    @property
    def resolved_lighting(self) -> Lighting:
        return self.lighting if self.lighting is not None else Lighting.from_seed(self.seed)

    def dvl_lost(self, time: float) -> bool:
        """True while ``time`` (s) lies inside a scheduled DVL-loss window."""
        return any(start <= time < end for start, end in self.dvl_loss_windows)

    def to_dict(self) -> dict:
        """JSON-able dict; ``Scenario.from_dict`` inverts it."""
        d = asdict(self)
        d["thruster_efficiency"] = list(self.thruster_efficiency)
        d["initial_pose"] = None if self.initial_pose is None else list(self.initial_pose)
        d["dvl_loss_windows"] = [list(w) for w in self.dvl_loss_windows]
        return d

    @staticmethod
    def from_dict(d: dict) -> Scenario:
        d = dict(d)
        if d.get("lighting") is not None:
            d["lighting"] = Lighting(**d["lighting"])
        if d.get("initial_pose") is not None:
            d["initial_pose"] = tuple(d["initial_pose"])
        d["thruster_efficiency"] = tuple(d.get("thruster_efficiency", (1.0,) * 8))
        d["dvl_loss_windows"] = tuple(tuple(w) for w in d.get("dvl_loss_windows", ()))
        return Scenario(**d)

    def with_changes(self, **changes) -> Scenario:
        return replace(self, **changes)


def _check_finite_range(name: str, value, low: float, high: float) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        number = math.nan
    if not math.isfinite(number) or not low <= number <= high:
        raise ValueError(f"{name}: must be a finite number in [{low}, {high}], got {value!r}")
    return number


def scenario_cell(scenario: Scenario) -> str:
    """The factor cell ``layout/jerlov/regime`` of a factorial scenario id."""
    return scenario.scenario_id.rsplit("/", 1)[0]


def factorial_scenarios(replicates: int = 5, duration: float = EVALUATION_DURATION,
                        dvl_loss_windows: tuple[tuple[float, float], ...] = DVL_LOSS_WINDOWS) -> list[Scenario]:
    """The paper's closed-loop design: 3 layouts x 4 Jerlov x 2 regimes x ``replicates``.

    Ids are ``layout/j0.10/regime/r<k>`` and stable. Every scenario is an independent draw: its
    seed comes from its whole id (layout, Jerlov, regime, replicate) and fixes the obstacle
    jitter, the lighting, the sensor-noise streams, the current heading, the shifted thruster
    efficiencies and a start-pose offset (``START_OFFSET_*``, set as ``initial_pose``). So the
    120 scenarios hold 120 distinct worlds, the cells share none, and the paper's bootstrap over
    the replicates within each cell resamples independent units (docs/simulator.md, "Scenarios").
    Pairing across controllers is structural: a scenario fully defines its world.
    """
    if replicates < 1:
        raise ValueError(f"replicates: must be >= 1, got {replicates}")
    scenarios = []
    for layout in EVALUATION_LAYOUTS:
        for jerlov in JERLOV_LEVELS:
            for regime in REGIMES:
                for rep in range(replicates):
                    scenario_id = f"{layout}/j{jerlov:.2f}/{regime}/r{rep}"
                    seed = _stable_seed(scenario_id)
                    rng = np.random.default_rng([seed, 3])
                    heading = float(rng.uniform(-math.pi, math.pi))
                    efficiencies = rng.uniform(*SHIFTED_EFFICIENCY, size=4)
                    if regime == "shifted":
                        current, eff = SHIFTED_CURRENT, (*efficiencies.tolist(), 1.0, 1.0, 1.0, 1.0)
                    else:
                        current, eff = NOMINAL_CURRENT, (1.0,) * 8
                    scenarios.append(Scenario(
                        layout=layout, jerlov=jerlov, current_speed=current, current_heading=heading,
                        thruster_efficiency=eff, initial_pose=offset_start_pose(layout, seed), seed=seed,
                        duration=duration, dvl_loss_windows=dvl_loss_windows, scenario_id=scenario_id))
    return scenarios


def offset_start_pose(layout: str, seed: int) -> tuple[float, float, float, float]:
    """The start pose (x, y, z m, yaw rad) of a factorial scenario: its layout's start moved by
    U(+-START_OFFSET_ALONG) along and U(+-START_OFFSET_ACROSS) across the start-goal route and
    turned by U(+-START_YAW_OFFSET), drawn from ``seed`` (its own stream: other draws unchanged)."""
    nominal = build_layout(layout, seed)
    x, y, z, yaw = nominal.start
    route = math.atan2(nominal.goal[1] - y, nominal.goal[0] - x)
    rng = np.random.default_rng([int(seed), 4])
    along = float(rng.uniform(-START_OFFSET_ALONG, START_OFFSET_ALONG))
    across = float(rng.uniform(-START_OFFSET_ACROSS, START_OFFSET_ACROSS))
    turn = float(rng.uniform(-START_YAW_OFFSET, START_YAW_OFFSET))

    def moved(a: float, c: float) -> tuple[float, float]:
        return x + a * math.cos(route) - c * math.sin(route), y + a * math.sin(route) + c * math.cos(route)

    if ROUTE_CLEARANCE_RULE:
        # Obstacles relative to the straight route: an offset may not bring the straight start-goal
        # line closer to an obstacle than the layout's own line (from its nominal start) minus
        # ROUTE_CLEARANCE_SLACK; otherwise the across offset is redrawn (same stream, <= 64 tries,
        # then none). docs/benchmark-calibration.md, lever 4.
        designed = route_clearance(nominal, (x, y))
        for _ in range(64):
            if route_clearance(nominal, moved(along, across)) >= designed - ROUTE_CLEARANCE_SLACK:
                break
            across = float(rng.uniform(-START_OFFSET_ACROSS, START_OFFSET_ACROSS))
        else:
            across = 0.0
    px, py = moved(along, across)
    return (px, py, z, yaw + turn)


def route_clearance(layout, start_xy: tuple[float, float], samples: int = 121) -> float:
    """Smallest horizontal distance (m) from the straight segment ``start_xy`` -> goal to the surface
    of any obstacle of ``layout`` (cylinders: centre distance minus radius; boxes: distance to the
    rotated rectangle); inf without obstacles. The hull's own half width is not subtracted."""
    t = np.linspace(0.0, 1.0, samples)
    px = start_xy[0] + t * (layout.goal[0] - start_xy[0])
    py = start_xy[1] + t * (layout.goal[1] - start_xy[1])
    best = math.inf
    for ob in layout.obstacles:
        dx, dy = px - ob.x, py - ob.y
        if ob.kind == "cylinder":
            d = np.hypot(dx, dy) - ob.size[0]
        else:
            c, s_ = math.cos(ob.yaw), math.sin(ob.yaw)
            lx, ly = np.abs(c * dx + s_ * dy) - ob.size[0], np.abs(-s_ * dx + c * dy) - ob.size[1]
            d = np.hypot(np.maximum(lx, 0.0), np.maximum(ly, 0.0)) + np.minimum(np.maximum(lx, ly), 0.0)
        best = min(best, float(d.min()))
    return best


def sample_training_scenario(seed: int, duration: float = 30.0) -> Scenario:
    """One randomized training scenario: a training layout family, its obstacles and pose, the
    lighting, one of the four Jerlov levels, a current of at most 0.12 m/s in any direction, and
    nominal actuators. No scheduled DVL loss (the robust methods drop the DVL in training)."""
    rng = np.random.default_rng([int(seed), 5])
    layout = TRAINING_LAYOUTS[int(rng.integers(len(TRAINING_LAYOUTS)))]
    return Scenario(layout=layout, jerlov=float(JERLOV_LEVELS[int(rng.integers(4))]),
                    current_speed=float(rng.uniform(0.0, TRAINING_MAX_CURRENT)),
                    current_heading=float(rng.uniform(-math.pi, math.pi)), seed=int(seed), duration=duration,
                    scenario_id=f"train/{layout}/s{seed}")
