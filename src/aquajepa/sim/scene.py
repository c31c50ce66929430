"""Scenes: layout descriptions (seabed, obstacles, start, goal) and the MJCF built from them.

Three unseen evaluation layouts (the paper's open arc, east corridor, north slalom) with
seed-dependent obstacle jitter, and four training layout families randomized by seed. Every
obstacle stands on the seabed and rises above the vehicle's depth, so it is a real contact and
a real sonar/camera target. The vehicle starts 3 m above a flat seabed at 5 m depth; goals lie
10-12 m away (reachable in 30 s at 0.4 m/s, well inside 55 s) and obstacles pass within about
1 m of the straight path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from aquajepa.facts import EVALUATION_LAYOUTS
from aquajepa.sim.vehicle import BLUEROV2_HEAVY, VehicleParams

SEABED_Z = -5.0  # m
START_Z = -2.0  # m: 3 m altitude

TRAINING_LAYOUTS: tuple[str, ...] = ("pillar_field", "wall_gap", "rock_garden", "channel")
OTHER_LAYOUTS: tuple[str, ...] = ("open_water",)  # no obstacles: tests, tuning, demos
ALL_LAYOUTS = EVALUATION_LAYOUTS + TRAINING_LAYOUTS + OTHER_LAYOUTS


@dataclass(frozen=True)
class Obstacle:
    """A vertical obstacle on the seabed. ``kind`` is ``cylinder`` (size = (radius,)) or ``box``
    (size = (half length, half width)); ``height`` in m above the seabed; ``yaw`` in rad."""

    kind: str
    x: float
    y: float
    size: tuple[float, ...]
    height: float = 4.0
    yaw: float = 0.0
    reflectivity: float = 0.9  # sonar material reflectivity in [0, 1]
    rgba: tuple[float, float, float, float] = (0.45, 0.42, 0.38, 1.0)


@dataclass(frozen=True)
class Layout:
    """Where things are: start pose (x, y, z, yaw), goal (x, y, z) and the obstacles."""

    name: str
    start: tuple[float, float, float, float]
    goal: tuple[float, float, float]
    obstacles: tuple[Obstacle, ...]
    seabed_z: float = SEABED_Z
    seabed_rgb: tuple[tuple[float, float, float], tuple[float, float, float]] = field(
        default=((0.55, 0.50, 0.38), (0.42, 0.38, 0.30)))


def _pillar(rng: np.random.Generator, x: float, y: float, radius: float, jitter: float) -> Obstacle:
    tone = rng.uniform(0.35, 0.55)
    return Obstacle("cylinder", x + rng.uniform(-jitter, jitter), y + rng.uniform(-jitter, jitter),
                    (radius,), reflectivity=rng.uniform(0.8, 1.0), rgba=(tone, tone * 0.95, tone * 0.85, 1.0))


def _wall(rng: np.random.Generator, x: float, y: float, half_length: float, yaw: float) -> Obstacle:
    tone = rng.uniform(0.3, 0.5)
    return Obstacle("box", x, y, (half_length, 0.2), yaw=yaw, reflectivity=rng.uniform(0.7, 0.95),
                    rgba=(tone * 0.9, tone, tone * 0.9, 1.0))


def _rock(rng: np.random.Generator, x: float, y: float) -> Obstacle:
    tone = rng.uniform(0.25, 0.45)
    half = (rng.uniform(0.3, 0.9), rng.uniform(0.3, 0.9))
    return Obstacle("box", x, y, half, height=rng.uniform(3.2, 4.5), yaw=rng.uniform(0, math.pi),
                    reflectivity=rng.uniform(0.6, 0.9), rgba=(tone, tone * 0.9, tone * 0.8, 1.0))


def _open_arc(rng: np.random.Generator) -> Layout:
    # Pillars on an arc 5.5 m out; the straight line to the goal passes about 0.8 m from one.
    obstacles = [_pillar(rng, 5.5 * math.cos(math.radians(b)), 5.5 * math.sin(math.radians(b)), 0.35, 0.25)
                 for b in (-55.0, -28.0, 12.0, 38.0, 62.0)]
    obstacles += [_pillar(rng, 8.8, -1.6, 0.4, 0.25), _pillar(rng, 9.2, 1.9, 0.4, 0.25)]
    return Layout("open_arc", (0.0, 0.0, START_Z, 0.0), (11.0, 0.0, START_Z), tuple(obstacles))


def _east_corridor(rng: np.random.Generator) -> Layout:
    shift = rng.uniform(-0.2, 0.2)
    yaw = rng.uniform(-0.04, 0.04)
    obstacles = (_wall(rng, 6.0, 1.6 + shift, 3.0, yaw), _wall(rng, 6.0, -1.6 + shift, 3.0, yaw),
                 _pillar(rng, 10.5, 1.2, 0.35, 0.2))
    return Layout("east_corridor", (0.0, 0.0, START_Z, 0.0), (12.0, 0.0, START_Z), obstacles)


def _north_slalom(rng: np.random.Generator) -> Layout:
    obstacles = tuple(_pillar(rng, side * 1.0, y, 0.4, 0.15)
                      for side, y in ((1.0, 3.0), (-1.0, 6.0), (1.0, 9.0)))
    return Layout("north_slalom", (0.0, 0.0, START_Z, math.pi / 2), (0.0, 12.0, START_Z), obstacles)


def _random_start_goal(rng: np.random.Generator) -> tuple[tuple[float, float, float, float], tuple[float, float, float]]:
    yaw = rng.uniform(-math.pi, math.pi)
    start = (rng.uniform(-1, 1), rng.uniform(-1, 1), START_Z + rng.uniform(-0.5, 0.5), yaw)
    bearing = yaw + rng.uniform(-0.6, 0.6)
    dist = rng.uniform(8.0, 12.0)
    goal = (start[0] + dist * math.cos(bearing), start[1] + dist * math.sin(bearing), START_Z)
    return start, goal


def _training_layout(family: str, rng: np.random.Generator) -> Layout:
    start, goal = _random_start_goal(rng)
    sx, sy = start[0], start[1]

    def away_from_start(x: float, y: float, min_dist: float = 1.8) -> tuple[float, float]:
        d = math.hypot(x - sx, y - sy)
        if d < min_dist:
            scale = min_dist / max(d, 1e-6)
            x, y = sx + (x - sx) * scale, sy + (y - sy) * scale
        return x, y

    obstacles: list[Obstacle] = []
    if family == "pillar_field":
        for _ in range(int(rng.integers(5, 10))):
            x, y = away_from_start(*rng.uniform(-8, 8, size=2))
            obstacles.append(_pillar(rng, x, y, rng.uniform(0.25, 0.6), 0.0))
    elif family == "wall_gap":
        theta = rng.uniform(-math.pi, math.pi)
        dist = rng.uniform(3.0, 6.0)
        cx, cy = sx + dist * math.cos(theta), sy + dist * math.sin(theta)
        gap = rng.uniform(1.4, 2.6)
        along = theta + math.pi / 2
        for side in (-1, 1):
            off = side * (gap / 2 + 2.5)
            obstacles.append(_wall(rng, cx + off * math.cos(along), cy + off * math.sin(along), 2.5, along))
        for _ in range(int(rng.integers(1, 4))):
            x, y = away_from_start(*rng.uniform(-7, 7, size=2))
            obstacles.append(_pillar(rng, x, y, rng.uniform(0.25, 0.5), 0.0))
    elif family == "rock_garden":
        for _ in range(int(rng.integers(5, 9))):
            x, y = away_from_start(*rng.uniform(-8, 8, size=2), min_dist=2.3)
            obstacles.append(_rock(rng, x, y))
    elif family == "channel":
        theta = rng.uniform(-math.pi, math.pi)
        width = rng.uniform(2.4, 3.6)
        normal = theta + math.pi / 2
        for seg in range(2):
            heading = theta + seg * rng.uniform(-0.5, 0.5)
            base = 2.5 + 5.0 * seg
            cx, cy = sx + base * math.cos(theta), sy + base * math.sin(theta)
            for side in (-1, 1):
                off = side * width / 2
                obstacles.append(_wall(rng, cx + off * math.cos(normal), cy + off * math.sin(normal), 2.5, heading))
    else:
        raise ValueError(f"layout: unknown layout {family!r}; known: {', '.join(ALL_LAYOUTS)}")
    return Layout(family, start, goal, tuple(obstacles))


def _open_water(rng: np.random.Generator) -> Layout:
    return Layout("open_water", (0.0, 0.0, START_Z, 0.0), (10.0, 0.0, START_Z), ())


_FIXED_BUILDERS = {"open_arc": _open_arc, "east_corridor": _east_corridor, "north_slalom": _north_slalom,
                   "open_water": _open_water}


# Calibration lever 5 (docs/benchmark-calibration.md): the evaluation layouts' along-route
# coordinates (goal distance, obstacle positions and wall lengths along the start-goal route)
# scaled by this factor; across-route offsets and obstacle sizes are kept, so every clearance to
# the straight route is unchanged. 1.0 = the layouts as drawn in docs/simulator.md.
EVALUATION_ROUTE_SCALE = 0.7


def _scale_along_route(layout: Layout, scale: float) -> Layout:
    """``layout`` with every point's along-route coordinate (from its start toward its goal)
    multiplied by ``scale``; boxes parallel to the route get their length scaled too."""
    if scale == 1.0:
        return layout
    x0, y0 = layout.start[0], layout.start[1]
    route = math.atan2(layout.goal[1] - y0, layout.goal[0] - x0)
    c, s_ = math.cos(route), math.sin(route)

    def move(x: float, y: float) -> tuple[float, float]:
        along, across = c * (x - x0) + s_ * (y - y0), -s_ * (x - x0) + c * (y - y0)
        along *= scale
        return x0 + c * along - s_ * across, y0 + s_ * along + c * across

    obstacles = []
    for ob in layout.obstacles:
        x, y = move(ob.x, ob.y)
        size = ob.size
        if ob.kind == "box" and abs(math.sin(ob.yaw - route)) < 0.1:  # a wall along the route
            size = (ob.size[0] * scale, *ob.size[1:])
        obstacles.append(replace(ob, x=x, y=y, size=size))
    gx, gy = move(layout.goal[0], layout.goal[1])
    return replace(layout, goal=(gx, gy, layout.goal[2]), obstacles=tuple(obstacles))


def build_layout(name: str, seed: int) -> Layout:
    """The layout ``name`` with its seed-dependent jitter (evaluation) or randomization (training)."""
    rng = np.random.default_rng([int(seed), 7])
    check_layout_name(name)
    if name in EVALUATION_LAYOUTS:
        return _scale_along_route(_FIXED_BUILDERS[name](rng), EVALUATION_ROUTE_SCALE)
    if name in _FIXED_BUILDERS:
        return _FIXED_BUILDERS[name](rng)
    return _training_layout(name, rng)


def check_layout_name(name: str) -> str:
    if name not in ALL_LAYOUTS:
        raise ValueError(f"layout: unknown layout {name!r}; known: {', '.join(ALL_LAYOUTS)}")
    return name


def _fmt(values) -> str:
    return " ".join(f"{float(v):.6g}" for v in values)


def build_mjcf(layout: Layout, lighting, image_size: tuple[int, int], camera_fovy: float,
               params: VehicleParams = BLUEROV2_HEAVY) -> str:
    """MJCF of the whole world: seabed, obstacles, lights and the vehicle as a free body.

    Hydrodynamics are not in the MJCF (MuJoCo has no buoyancy or Fossen damping): the vehicle
    module applies them every physics step. Added mass enters as dof armature after compiling.
    """
    height, width = image_size
    (r1, g1, b1), (r2, g2, b2) = layout.seabed_rgb
    obstacles_xml = []
    for i, ob in enumerate(layout.obstacles):
        zc = layout.seabed_z + ob.height / 2
        quat = (math.cos(ob.yaw / 2), 0.0, 0.0, math.sin(ob.yaw / 2))
        if ob.kind == "cylinder":
            size = (ob.size[0], ob.height / 2)
        elif ob.kind == "box":
            size = (ob.size[0], ob.size[1], ob.height / 2)
        else:
            raise ValueError(f"obstacles[{i}].kind: unknown obstacle kind {ob.kind!r}")
        obstacles_xml.append(
            f'<geom name="obstacle{i}" type="{ob.kind}" pos="{_fmt((ob.x, ob.y, zc))}" quat="{_fmt(quat)}" '
            f'size="{_fmt(size)}" rgba="{_fmt(ob.rgba)}" group="0"/>')
    sx, sy, sz, syaw = layout.start
    quat = (math.cos(syaw / 2), 0.0, 0.0, math.sin(syaw / 2))
    sun_dir = (math.cos(lighting.sun_elevation) * math.cos(lighting.sun_azimuth),
               math.cos(lighting.sun_elevation) * math.sin(lighting.sun_azimuth),
               -math.sin(lighting.sun_elevation))
    amb = lighting.ambient
    cam = params.camera_position
    return f"""<mujoco model="aquajepa_{layout.name}">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.02" integrator="implicitfast" gravity="0 0 -{9.81}"/>
  <visual>
    <global offwidth="{width}" offheight="{height}" fovy="{camera_fovy}"/>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="{amb} {amb} {amb}" diffuse="0 0 0" specular="0 0 0"/>
    <map znear="0.002" zfar="1.0"/>
  </visual>
  <statistic extent="40" center="0 0 -2"/>
  <asset>
    <texture name="seabed" type="2d" builtin="checker" width="128" height="128" rgb1="{r1} {g1} {b1}"
             rgb2="{r2} {g2} {b2}" mark="random" random="0.08" markrgb="{r2 * 0.7} {g2 * 0.7} {b2 * 0.7}"/>
    <material name="seabed" texture="seabed" texrepeat="24 24" specular="0" shininess="0"/>
  </asset>
  <worldbody>
    <light name="sun" directional="true" castshadow="false" dir="{_fmt(sun_dir)}"
           diffuse="{lighting.sun} {lighting.sun} {lighting.sun}" specular="0 0 0"/>
    <geom name="seabed" type="plane" pos="0 0 {layout.seabed_z}" size="40 40 4" material="seabed" group="0"/>
    {chr(10).join('    ' + x for x in obstacles_xml).strip()}
    <body name="rov" pos="{_fmt((sx, sy, sz))}" quat="{_fmt(quat)}">
      <freejoint name="rov"/>
      <inertial pos="0 0 0" mass="{params.mass}" diaginertia="{_fmt(params.inertia)}"/>
      <geom name="hull" type="box" size="{_fmt(params.hull_half_size)}" rgba="0.1 0.1 0.12 1" group="1"
            friction="0.6 0.005 0.0001"/>
      <camera name="front" pos="{_fmt(cam)}" xyaxes="0 -1 0 {math.sin(0.17):.6g} 0 {math.cos(0.17):.6g}"
              fovy="{camera_fovy}"/>
      <light name="lamp" pos="{_fmt((cam[0], 0.0, cam[2] + 0.05))}" dir="1 0 -0.15" cutoff="55" exponent="6"
             attenuation="1 0 0" castshadow="false" diffuse="{lighting.lamp} {lighting.lamp} {lighting.lamp}"
             specular="0 0 0"/>
    </body>
  </worldbody>
</mujoco>
"""
