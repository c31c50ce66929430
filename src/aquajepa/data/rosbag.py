"""Import ROS 1 / ROS 2 bags (Stonefish or a real BlueROV2) into the episode schema via ``rosbags``.

Each required topic is read, converted to schema units and frames, and resampled onto a 10 Hz
tick grid by zero-order hold: at tick ``t`` a stream takes its newest message stamped at or
before ``t``, so observations stay causal. The tick grid spans the time every required topic
covers. Fail-closed: a missing required topic, a stamp that goes back in arrival order, a
non-finite value, a non-unit attitude quaternion, a message older than the tolerance at a tick,
a gap between consecutive messages longer than the tolerance, or a different bag under an
episode name the store already holds raises :class:`BagImportError` naming the bag, the topic
and the time; nothing is written.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.resources
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from aquajepa.data.schema import STREAMS, Episode, EpisodeRejected, validate_episode
from aquajepa.sim.frames import quaternion_multiply, quaternion_rotate

if TYPE_CHECKING:
    from aquajepa.data.store import EpisodeStore

TOPIC_MAP_FORMAT = "aquajepa-topic-map/1"
DEFAULT_TOPIC_MAP = "stonefish_bluerov2.yaml"
REQUIRED_STREAMS = ("camera", "sonar", "imu", "dvl", "altitude", "pressure", "command")
OPTIONAL_STREAMS = ("odometry",)
# An attitude quaternion is accepted when | |q| - 1 | <= this (float32 round-off of a unit
# quaternion is ~1e-7; an all-zero or unnormalised quaternion is a sensor fault, not an attitude).
QUATERNION_NORM_TOLERANCE = 1e-3
# Episode attribute holding the digest of the messages an episode was imported from.
BAG_DIGEST_ATTR = "bag_digest"

# stonefish_ros/msg/DVL and DVLBeam as published by stonefish_ros (registered when a bag carries
# no definitions, e.g. ROS 2 bags written before definitions were embedded).
STONEFISH_DVL_BEAM_MSG = """float64 range
float64 range_covariance
float64 velocity
float64 velocity_covariance
geometry_msgs/PoseStamped pose
"""
STONEFISH_DVL_MSG = """std_msgs/Header header
geometry_msgs/Vector3 velocity
float64[9] velocity_covariance
float64 altitude
stonefish_ros/DVLBeam[] beams
"""


class BagImportError(EpisodeRejected):
    """A bag cannot become a valid episode; the message names the bag, topic and time."""


# ------------------------------------------------------------------------------------ topic map
@dataclasses.dataclass(frozen=True)
class TopicMap:
    """Parsed topic map: per-stream settings (``topic`` plus converter options), rate, tolerance."""

    streams: dict[str, dict[str, Any]]
    rate_hz: float = 10.0
    tolerance_s: float = 0.15
    frames: str = "ned_frd"

    def to_dict(self) -> dict[str, Any]:
        return {"format": TOPIC_MAP_FORMAT, "rate_hz": self.rate_hz, "tolerance_s": self.tolerance_s,
                "frames": self.frames, "streams": self.streams}


def load_topic_map(path: str | os.PathLike[str] | None = None, tolerance_s: float | None = None) -> TopicMap:
    """Read a topic map YAML (the packaged Stonefish BlueROV2 map when ``path`` is None)."""
    import yaml

    if path is None:
        text = importlib.resources.files("aquajepa.data.topics").joinpath(DEFAULT_TOPIC_MAP).read_text()
        source = f"<default {DEFAULT_TOPIC_MAP}>"
    else:
        text, source = Path(path).read_text(), str(path)
    raw = yaml.safe_load(text) or {}
    if raw.get("format", TOPIC_MAP_FORMAT) != TOPIC_MAP_FORMAT:
        raise ValueError(f"{source}: format {raw.get('format')!r} is not {TOPIC_MAP_FORMAT!r}")
    streams = raw.get("streams")
    if not isinstance(streams, dict):
        raise ValueError(f"{source}: 'streams' must map stream names to settings")
    unknown = sorted(set(streams) - set(REQUIRED_STREAMS) - set(OPTIONAL_STREAMS))
    if unknown:
        raise ValueError(f"{source}: unknown streams {unknown}; known: {REQUIRED_STREAMS + OPTIONAL_STREAMS}")
    absent = [s for s in REQUIRED_STREAMS if s not in streams]
    if absent:
        raise ValueError(f"{source}: streams {absent} are required in a topic map")
    for name, settings in streams.items():
        if not isinstance(settings, dict) or not isinstance(settings.get("topic"), str):
            raise ValueError(f"{source}: streams.{name}.topic must be a topic name")
    frames = raw.get("frames", "ned_frd")
    if frames not in ("ned_frd", "enu_flu"):
        raise ValueError(f"{source}: frames must be 'ned_frd' or 'enu_flu', got {frames!r}")
    order = streams["command"].get("order", list(range(8)))
    if sorted(order) != list(range(8)):
        raise ValueError(f"{source}: streams.command.order must be a permutation of 0..7, got {order}")
    rate = float(raw.get("rate_hz", 10.0))
    tol = float(tolerance_s if tolerance_s is not None else raw.get("tolerance_s", 0.15))
    if rate <= 0 or tol <= 0:
        raise ValueError(f"{source}: rate_hz and tolerance_s must be positive, got {rate}, {tol}")
    return TopicMap(streams={k: dict(v) for k, v in streams.items()}, rate_hz=rate, tolerance_s=tol, frames=frames)


def stonefish_typestore(ros1: bool = False):
    """A ``rosbags`` typestore with the standard messages plus ``stonefish_ros/msg/DVL``."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    types = {}
    types.update(get_types_from_msg(STONEFISH_DVL_BEAM_MSG, "stonefish_ros/msg/DVLBeam"))
    types.update(get_types_from_msg(STONEFISH_DVL_MSG, "stonefish_ros/msg/DVL"))
    store.register(types)
    return store


# ------------------------------------------------------------------------------ frame handling
_Q_ENU_FROM_NED = np.array([0.0, np.sqrt(0.5), np.sqrt(0.5), 0.0])  # 180 deg about (1, 1, 0)/sqrt(2)
_Q_FRD_FROM_FLU = np.array([0.0, 1.0, 0.0, 0.0])                    # 180 deg about x


def body_vector_to_flu(v: np.ndarray, frames: str) -> np.ndarray:
    """Body-frame vectors (..., 3) from the bag's convention to FLU."""
    v = np.asarray(v, float)
    return v * np.array([1.0, -1.0, -1.0]) if frames == "ned_frd" else v


def world_vector_to_enu(v: np.ndarray, frames: str) -> np.ndarray:
    """World-frame vectors (..., 3) from the bag's convention to ENU (NED: x north, y east, z down)."""
    v = np.asarray(v, float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1) if frames == "ned_frd" else v


def orientation_to_enu_flu(q_wxyz: np.ndarray, frames: str) -> np.ndarray:
    """Body->world quaternions (..., 4) wxyz to ENU/FLU, sign fixed so that w >= 0."""
    q = np.asarray(q_wxyz, float)
    if frames == "ned_frd":
        q = quaternion_multiply(quaternion_multiply(_Q_ENU_FROM_NED, q), _Q_FRD_FROM_FLU)
    return np.where(q[..., :1] < 0, -q, q)


# ------------------------------------------------------------------------------- message decode
def _stamp(msg: Any, bag_time_ns: int, use_header: bool) -> float:
    header = getattr(msg, "header", None)
    if use_header and header is not None:
        return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)
    return 1e-9 * bag_time_ns


def image_to_array(msg: Any) -> np.ndarray:
    """``sensor_msgs/Image`` -> (H, W, C) numpy array in its native dtype (row stride respected)."""
    layouts = {"rgb8": (np.uint8, 3), "bgr8": (np.uint8, 3), "rgba8": (np.uint8, 4), "bgra8": (np.uint8, 4),
               "mono8": (np.uint8, 1), "8UC1": (np.uint8, 1), "8UC3": (np.uint8, 3), "mono16": (np.uint16, 1),
               "16UC1": (np.uint16, 1), "32FC1": (np.float32, 1)}
    if msg.encoding not in layouts:
        raise ValueError(f"unsupported image encoding {msg.encoding!r}; supported: {sorted(layouts)}")
    dtype, channels = layouts[msg.encoding]
    dtype = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    row_items = msg.step // dtype.itemsize
    flat = np.frombuffer(np.asarray(msg.data, np.uint8).tobytes(), dtype=dtype)
    rows = flat.reshape(msg.height, row_items)[:, : msg.width * channels]
    image = rows.reshape(msg.height, msg.width, channels).astype(dtype.newbyteorder("="))
    if msg.encoding.startswith("bgr"):
        image = image[..., [2, 1, 0, *range(3, channels)]]
    return image


def _camera_rgb(msg: Any, _: Mapping[str, Any]) -> np.ndarray:
    image = image_to_array(msg)
    if image.dtype != np.uint8:
        raise ValueError(f"camera image must be 8-bit, got encoding {msg.encoding!r}")
    return np.repeat(image, 3, axis=2) if image.shape[2] == 1 else image[..., :3]


def _sonar_polar(msg: Any, settings: Mapping[str, Any]) -> np.ndarray:
    image = image_to_array(msg)
    if image.shape[2] != 1:
        image = image.mean(axis=2, keepdims=True)
    scale = {np.dtype(np.uint8): 255.0, np.dtype(np.uint16): 65535.0}.get(image.dtype, 1.0)
    polar = image[..., 0].astype(np.float32) / np.float32(scale)
    if not np.isfinite(polar).all():  # 32FC1 images can carry NaN/Inf; clipping would keep NaN
        row, column = np.argwhere(~np.isfinite(polar))[0]
        raise ValueError(f"image pixel (row {row}, column {column}) is {polar[row, column]} (not finite)")
    if settings.get("near_range", "first_row") == "last_row":
        polar = polar[::-1] if settings.get("layout", "bins_by_beams") == "bins_by_beams" else polar[:, ::-1]
    if settings.get("layout", "bins_by_beams") == "bins_by_beams":
        polar = polar.T
    return np.ascontiguousarray(np.clip(polar, 0.0, 1.0))


def _require_finite(values: np.ndarray, fields: Sequence[str]) -> None:
    """Raise ``ValueError`` naming the first non-finite entry of ``values`` (labelled by ``fields``)."""
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise ValueError(f"{fields[bad[0]]} is {values[bad[0]]} (not finite)")


def _require_unit_quaternion(q_wxyz: np.ndarray, field: str, hint: str = "") -> None:
    """Raise ``ValueError`` unless | |q| - 1 | <= :data:`QUATERNION_NORM_TOLERANCE`."""
    norm = float(np.linalg.norm(q_wxyz))
    if not abs(norm - 1.0) <= QUATERNION_NORM_TOLERANCE:
        raise ValueError(f"{field} quaternion (w, x, y, z) = {tuple(float(v) for v in q_wxyz)} has norm {norm:.6f}, "
                         f"not 1 within {QUATERNION_NORM_TOLERANCE}{hint}")


def _xyz(prefix: str) -> list[str]:
    return [f"{prefix}.{axis}" for axis in "xyz"]


IMU_RATE_FIELDS = (*_xyz("angular_velocity"), *_xyz("linear_acceleration"))
ODOMETRY_FIELDS = (*_xyz("pose.pose.position"), *(f"pose.pose.orientation.{c}" for c in "wxyz"),
                   *_xyz("twist.twist.linear"), *_xyz("twist.twist.angular"))


def _imu(msg: Any, _: Mapping[str, Any]) -> np.ndarray:
    o, w, a = msg.orientation, msg.angular_velocity, msg.linear_acceleration
    values = np.array([w.x, w.y, w.z, a.x, a.y, a.z, o.w, o.x, o.y, o.z], float)
    _require_finite(values[:6], IMU_RATE_FIELDS)
    # An IMU without an orientation estimate says so with covariance -1 (sensor_msgs/Imu) and sends
    # zeros or NaN; the unit check below refuses either (NaN fails the comparison), naming the cause.
    no_estimate = np.size(msg.orientation_covariance) and msg.orientation_covariance[0] == -1
    _require_unit_quaternion(values[6:10], "orientation", " (orientation_covariance[0] = -1: the IMU publishes "
                             "no orientation, which the schema needs)" if no_estimate else "")
    return values


def _dvl(msg: Any, _: Mapping[str, Any]) -> np.ndarray:
    """-> (vx, vy, vz, valid). Stonefish marks an invalid reading with covariance -1."""
    if hasattr(msg, "velocity_covariance"):  # stonefish_ros/DVL (and UUV-simulator style DVLs)
        vel, cov = msg.velocity, np.asarray(msg.velocity_covariance)
        valid = bool(cov.size == 0 or cov[0] >= 0) and np.isfinite(msg.altitude) and msg.altitude > 0
    elif hasattr(msg, "twist") and hasattr(msg.twist, "twist"):  # TwistWithCovarianceStamped / Odometry
        vel, cov = msg.twist.twist.linear, np.asarray(msg.twist.covariance)
        valid = bool(cov.size == 0 or cov[0] >= 0)
    else:
        raise ValueError(f"unsupported DVL message type {type(msg).__name__}")
    v = np.array([vel.x, vel.y, vel.z], float)
    valid = valid and bool(np.isfinite(v).all())
    return np.array([*v, float(valid)])


def _range(msg: Any, _: Mapping[str, Any]) -> np.ndarray:
    r = float(msg.range)
    valid = np.isfinite(r) and msg.min_range <= r <= msg.max_range
    return np.array([r if valid else 0.0, float(valid)])


def _pressure(msg: Any, settings: Mapping[str, Any]) -> np.ndarray:
    pressure = np.array([float(msg.fluid_pressure)])
    _require_finite(pressure, ("fluid_pressure",))
    return pressure - float(settings.get("offset_pa", 0.0))


def _command(msg: Any, settings: Mapping[str, Any]) -> np.ndarray:
    data = np.asarray(msg.data, float)
    if data.shape != (8,):
        raise ValueError(f"command message has {data.size} values, expected 8")
    _require_finite(data, [f"data[{j}]" for j in range(8)])
    order = np.asarray(settings.get("order", list(range(8))))
    return (data[order] - float(settings.get("offset", 0.0))) / float(settings.get("scale", 1.0))


def _odometry(msg: Any, _: Mapping[str, Any]) -> np.ndarray:
    p, o = msg.pose.pose.position, msg.pose.pose.orientation
    v, w = msg.twist.twist.linear, msg.twist.twist.angular
    values = np.array([p.x, p.y, p.z, o.w, o.x, o.y, o.z, v.x, v.y, v.z, w.x, w.y, w.z], float)
    _require_finite(values, ODOMETRY_FIELDS)
    _require_unit_quaternion(values[3:7], "pose.pose.orientation")
    return values


DECODERS = {"camera": _camera_rgb, "sonar": _sonar_polar, "imu": _imu, "dvl": _dvl, "altitude": _range,
            "pressure": _pressure, "command": _command, "odometry": _odometry}


@dataclasses.dataclass
class StreamSamples:
    """All decoded messages of one stream in arrival order (stamps never decrease).

    ``stamps`` (N,) s (header or bag time, see the topic map), ``values`` (N, ...) decoded values.
    """

    topic: str
    stamps: np.ndarray
    values: np.ndarray


@dataclasses.dataclass
class BagContents:
    """What an import takes from one bag: decoded ``streams`` and the ``digest`` of their messages.

    ``digest`` is ``"sha256:<hex>"`` over every message of the mapped topics in bag order (topic,
    type, record time in ns, serialized bytes): the same recording gives the same digest however
    it is stored (ROS 2 sqlite3 or mcap, a re-indexed ROS 1 bag), a different one a different digest.
    """

    streams: dict[str, StreamSamples]
    digest: str


@dataclasses.dataclass
class _Collected:
    """Decoded messages of one stream as they arrive: stamps (s), record times (ns), values."""

    stamps: list[float] = dataclasses.field(default_factory=list)
    record_ns: list[int] = dataclasses.field(default_factory=list)
    values: list[np.ndarray] = dataclasses.field(default_factory=list)


def _first_backward_stamp(bag: Path, streams: Mapping[str, _Collected], topic_map: TopicMap,
                          start_ns: int) -> str | None:
    """Describe the earliest (by arrival) stamp that goes back on its topic, or None.

    Equal consecutive stamps are allowed (a coarse sensor clock); the hold then uses the message
    that arrived last. A decrease is a clock jump or reset: sorting would shift the stream in
    time against the others, so the import refuses it.
    """
    found = []
    for name, got in streams.items():
        stamps = np.asarray(got.stamps)
        back = np.flatnonzero(np.diff(stamps) < 0)
        if back.size:
            k = int(back[0]) + 1
            found.append((got.record_ns[k], name, k, stamps[k - 1], stamps[k]))
    if not found:
        return None
    record_ns, name, k, before, after = min(found)
    others = f"; {len(found) - 1} other topic(s) go back too" if len(found) > 1 else ""
    return (f"{bag}: topic {topic_map.streams[name]['topic']!r} ({name}): stamp goes back {before - after:.3f} s "
            f"at t={1e-9 * (record_ns - start_ns):.3f} s (message {k} on the topic, stamp {after:.3f} after "
            f"{before:.3f}){others}; stamps must not decrease in arrival order (a sensor clock jump or reset?)")


def read_bag(bag: str | os.PathLike[str], topic_map: TopicMap) -> BagContents:
    """Decode every mapped topic of ``bag`` (a ROS 1 ``.bag`` file or a ROS 2 bag directory).

    Messages are taken in arrival order (the bag's record times). Errors name the bag, the topic
    and the time ``t`` in s since the bag's first record, with the message's index on its topic.
    """
    from rosbags.highlevel import AnyReader

    bag = Path(bag)
    if not bag.exists():
        raise BagImportError(f"{bag}: no such bag")
    ros1 = bag.suffix == ".bag"
    by_topic: dict[str, list[str]] = {}
    for name, settings in topic_map.streams.items():
        by_topic.setdefault(settings["topic"], []).append(name)
    collected = {name: _Collected() for name in topic_map.streams}
    digest = hashlib.sha256()
    try:
        with AnyReader([bag], default_typestore=stonefish_typestore(ros1)) as reader:
            start_ns = reader.start_time if reader.connections else 0
            span = (1e-9 * start_ns, 1e-9 * reader.end_time) if reader.connections else (0.0, 0.0)
            present = {c.topic for c in reader.connections}
            for name in REQUIRED_STREAMS:
                topic = topic_map.streams[name]["topic"]
                if topic not in present:
                    raise BagImportError(f"{bag}: required topic {topic!r} ({name}) is missing; the bag spans "
                                         f"{span[0]:.3f}-{span[1]:.3f} s and has topics {sorted(present)}")
            connections = [c for c in reader.connections if c.topic in by_topic]
            for connection, bag_time_ns, raw in reader.messages(connections=connections):
                raw = bytes(raw)
                for part in (connection.topic.encode(), b"\0", connection.msgtype.encode(), b"\0",
                             bag_time_ns.to_bytes(8, "little", signed=True), len(raw).to_bytes(8, "little"), raw):
                    digest.update(part)
                msg = reader.deserialize(raw, connection.msgtype)
                for name in by_topic[connection.topic]:
                    settings, got = topic_map.streams[name], collected[name]
                    stamp = _stamp(msg, bag_time_ns, settings.get("stamp", "header") == "header")
                    try:
                        value = DECODERS[name](msg, settings)
                    except (ValueError, AttributeError) as exc:  # AttributeError: a type the stream cannot use
                        raise BagImportError(
                            f"{bag}: topic {connection.topic!r} ({connection.msgtype}) as {name} at "
                            f"t={1e-9 * (bag_time_ns - start_ns):.3f} s (message {len(got.stamps)} on the topic, "
                            f"stamp {stamp:.3f}): {exc}") from exc
                    got.stamps.append(stamp)
                    got.record_ns.append(bag_time_ns)
                    got.values.append(value)
    except BagImportError:
        raise
    except Exception as exc:  # rosbags raises its own reader/serde errors
        detail = " ".join(str(exc).split())  # one line
        raise BagImportError(f"{bag}: cannot read bag ({type(exc).__name__}: {detail})") from exc
    collected = {name: got for name, got in collected.items() if got.stamps}
    backward = _first_backward_stamp(bag, collected, topic_map, start_ns)
    if backward:
        raise BagImportError(backward)
    out = {}
    for name, got in collected.items():
        topic = topic_map.streams[name]["topic"]
        if name in ("camera", "sonar") and len({v.shape for v in got.values}) > 1:
            raise BagImportError(f"{bag}: topic {topic!r} changes image size within the bag")
        out[name] = StreamSamples(topic, np.asarray(got.stamps), np.stack(got.values))
    return BagContents(out, f"sha256:{digest.hexdigest()}")


# ------------------------------------------------------------------------------------ resample
def hold_indices(stamps: np.ndarray, ticks: np.ndarray, tolerance: float, topic: str, origin: float) -> np.ndarray:
    """Index of the newest sample at or before each tick (zero-order hold), fail-closed.

    Raises :class:`BagImportError` naming ``topic`` and the time (relative to ``origin`` and
    absolute) when a tick has no sample, its newest sample is older than ``tolerance`` s, or two
    consecutive samples within the ticked span are more than ``tolerance`` s apart.
    """
    idx = np.searchsorted(stamps, ticks, side="right") - 1
    if (idx < 0).any():
        k = int(np.flatnonzero(idx < 0)[0])
        raise BagImportError(f"topic {topic!r}: no message at or before t={ticks[k] - origin:.3f} s "
                             f"(bag time {ticks[k]:.3f})")
    age = ticks - stamps[idx]
    first, last = int(idx[0]), int(idx[-1])
    gaps = np.diff(stamps[first:last + 1])
    if gaps.size and gaps.max() > tolerance:
        j = first + int(np.argmax(gaps > tolerance))
        raise BagImportError(f"topic {topic!r}: gap of {stamps[j + 1] - stamps[j]:.3f} s after t={stamps[j] - origin:.3f} s "
                             f"(bag time {stamps[j]:.3f}) exceeds the tolerance {tolerance} s")
    if (age > tolerance).any():
        k = int(np.flatnonzero(age > tolerance)[0])
        raise BagImportError(f"topic {topic!r}: newest message at t={ticks[k] - origin:.3f} s is {age[k]:.3f} s old "
                             f"(bag time {ticks[k]:.3f}), tolerance {tolerance} s")
    return idx


def streams_to_episodes(streams: Mapping[str, StreamSamples], topic_map: TopicMap, bag_name: str,
                        episode_duration: float | None = None, bag_digest: str | None = None) -> list[Episode]:
    """Resample decoded streams onto the tick grid and build validated episodes.

    The grid starts at the latest first stamp of the required streams and ends at the earliest
    last stamp; with ``episode_duration`` (s) it is cut into consecutive episodes of that length
    (a shorter remainder becomes its own episode if it has at least ten ticks). ``bag_digest``
    (:attr:`BagContents.digest`) is recorded in each episode's ``bag_digest`` attribute.
    """
    for name in REQUIRED_STREAMS:
        if name not in streams:
            raise BagImportError(f"{bag_name}: required stream {name} (topic "
                                 f"{topic_map.streams[name]['topic']!r}) has no messages")
    dt = 1.0 / topic_map.rate_hz
    tol = topic_map.tolerance_s
    start = max(float(streams[n].stamps[0]) for n in REQUIRED_STREAMS)
    end = min(float(streams[n].stamps[-1]) for n in REQUIRED_STREAMS)
    num_ticks = int(np.floor((end - start) / dt + 1e-9)) + 1 if end >= start else 0
    if num_ticks < 2:
        raise BagImportError(f"{bag_name}: required topics overlap for only {max(0.0, end - start):.3f} s")
    ticks = start + dt * np.arange(num_ticks)
    streams = dict(streams)
    held = {name: hold_indices(s.stamps, ticks, tol, f"{bag_name}:{s.topic}", start) for name, s in streams.items()}

    def pick(name: str) -> np.ndarray:
        return streams[name].values[held[name]]

    frames = topic_map.frames
    imu, dvl, alt = pick("imu"), pick("dvl"), pick("altitude")
    dvl_valid = (dvl[:, 3] > 0.5) & (alt[:, 1] > 0.5)
    velocity = np.where(dvl_valid[:, None], body_vector_to_flu(dvl[:, :3], frames), 0.0)
    proprio = np.concatenate([
        velocity,
        body_vector_to_flu(imu[:, 0:3], frames),
        body_vector_to_flu(imu[:, 3:6], frames),
        orientation_to_enu_flu(imu[:, 6:10], frames),
        pick("pressure"),
        np.where(dvl_valid, alt[:, 0], 0.0)[:, None],
    ], axis=1).astype(np.float32)
    privileged = None
    if "odometry" in streams:
        odo = pick("odometry")
        quat = orientation_to_enu_flu(odo[:, 3:7], frames)
        body_velocity = body_vector_to_flu(odo[:, 7:10], frames)  # Odometry twist is in the child (body) frame
        privileged = {"position": world_vector_to_enu(odo[:, 0:3], frames), "quaternion": quat,
                      "velocity": quaternion_rotate(quat, body_velocity),
                      "angular_velocity": body_vector_to_flu(odo[:, 10:13], frames)}
    stamps = {s: streams[s].stamps[held[s]] - start for s in STREAMS}  # altitude is checked, not stored
    camera, sonar = pick("camera"), pick("sonar")
    commands = pick("command").astype(np.float32)

    per_episode = num_ticks if episode_duration is None else max(1, int(round(episode_duration / dt)))
    episodes = []
    for segment, begin in enumerate(range(0, num_ticks, per_episode)):
        rows = slice(begin, min(begin + per_episode, num_ticks))
        length = rows.stop - rows.start
        if segment > 0 and length < 10:
            break
        eid = bag_name if episode_duration is None else f"{bag_name}-s{segment:03d}"
        episode = Episode(
            time=dt * np.arange(rows.start, rows.stop, dtype=np.float64),  # exact grid, relative to start
            stamps={s: v[rows].copy() for s, v in stamps.items()},
            camera=np.ascontiguousarray(camera[rows]),
            sonar=np.ascontiguousarray(sonar[rows], dtype=np.float32),
            proprio=proprio[rows].copy(),
            mask=np.ones((length, 3), np.float32),
            dvl_valid=dvl_valid[rows].copy(),
            commands=commands[rows].copy(),
            privileged=None if privileged is None else {k: v[rows].copy() for k, v in privileged.items()},
            attrs={"episode_id": eid, "source": "rosbag",
                   "scenario": {"source": "rosbag", "bag": bag_name, "segment": segment,
                                "time_origin": float(start), "frames": frames},
                   "topics": {n: s["topic"] for n, s in topic_map.streams.items()},
                   **({BAG_DIGEST_ATTR: bag_digest} if bag_digest else {})},
            control_dt=dt,
            stamp_tolerance=tol,
        )
        try:
            validate_episode(episode)
        except EpisodeRejected as exc:
            raise BagImportError(f"{bag_name}: {exc}") from exc
        episodes.append(episode)
    return episodes


def bag_episode_name(bag: str | os.PathLike[str]) -> str:
    """Episode id stem of a bag: its file or directory name without the extension."""
    path = Path(bag)
    name = path.name[:-4] if path.suffix == ".bag" else path.name
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name) or "bag"


def _check_episode_name(name: str) -> str:
    if not name or not all(ch.isalnum() or ch in "-_" for ch in name):
        raise ValueError(f"episode name {name!r} must be non-empty letters, digits, '-' or '_'")
    return name


def _refuse_different_bags(store: EpisodeStore, episodes: Sequence[Episode], sources: Mapping[str, str]) -> None:
    """Raise :class:`BagImportError` if a stored episode of the same id came from other content.

    The same bag imported again is skipped by the caller. Episodes imported before digests were
    recorded are compared by their array checksums instead.
    """
    from aquajepa.data.store import _checksum

    for episode in episodes:
        eid = episode.episode_id
        if not store.has_episode(eid):
            continue
        stored = store.episode_attrs(eid)
        new_digest = episode.attrs.get(BAG_DIGEST_ATTR)
        if BAG_DIGEST_ATTR in stored:
            same = stored[BAG_DIGEST_ATTR] == new_digest
        else:
            same = stored.get("checksums") == {k: _checksum(np.ascontiguousarray(v)) for k, v in episode.arrays().items()}
        if not same:
            raise BagImportError(
                f"{sources[eid]}: episode {eid!r} in {store.path} was imported from a different bag "
                f"({stored.get(BAG_DIGEST_ATTR, 'other content')}, this bag {new_digest}); import this bag under "
                f"another name (--name NEW) or into another --out, or delete {store.episodes_dir / eid} to replace it")


def import_bags(bags: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str], topic_map: TopicMap,
                split: str | None = None, seed: int = 0, episode_duration: float | None = None,
                names: Sequence[str] | None = None) -> list[str]:
    """Import ``bags`` into the store at ``out``; returns the new episode ids.

    Episode ids are ``names`` (one per bag) or the bags' file names (:func:`bag_episode_name`).
    All bags are converted and validated, and checked against the store, before anything is
    written (fail-closed for the whole call). Episodes go to ``split`` when given, else by the
    80/10/10 rule over this call's new episodes. Re-importing the same bag into a store made with
    the same topic map skips its stored episodes (they keep their split); a different bag under a
    stored episode id raises :class:`BagImportError`.
    """
    from aquajepa.data.store import SPLITS, EpisodeStore, assign_splits

    if split is not None and split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    if names is None:
        names = [bag_episode_name(b) for b in bags]
    elif len(names) != len(bags):
        raise ValueError(f"{len(names)} episode name(s) for {len(bags)} bag(s); give one name per bag")
    names = [_check_episode_name(n) for n in names]
    if len(set(names)) != len(names):
        raise ValueError(f"bags must have distinct names, got {names}")
    episodes, sources = [], {}
    for bag, name in zip(bags, names, strict=True):
        contents = read_bag(bag, topic_map)
        converted = streams_to_episodes(contents.streams, topic_map, name, episode_duration, contents.digest)
        episodes.extend(converted)
        sources.update({e.episode_id: str(bag) for e in converted})
    config = {"importer": "rosbag", "topic_map": topic_map.to_dict(), "episode_duration": episode_duration}
    store = EpisodeStore.create(out, config, {s: [] for s in SPLITS})
    _refuse_different_bags(store, episodes, sources)
    new_ids = [e.episode_id for e in episodes if store.split_of(e.episode_id) is None]
    store.extend_splits({split: new_ids} if split else assign_splits(new_ids, seed))
    written = []
    for episode in episodes:
        if not store.has_episode(episode.episode_id):
            store.write_episode(episode)
            written.append(episode.episode_id)
    store.sync_manifest()
    return written
