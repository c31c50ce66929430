"""Shared builders for the data-stage tests: synthetic episodes and real ROS 1 / ROS 2 bags."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

BAG_T0 = 1_700_000_000.0  # absolute bag start, s (like a real recording)
IMAGE_HW = (6, 8)
SONAR_BINS_BEAMS = (10, 12)  # image rows = range bins, columns = beams
RATES_HZ = {"camera": 10.0, "sonar": 10.0, "imu": 50.0, "dvl": 10.0, "altitude": 10.0, "pressure": 10.0,
            "command": 10.0, "odometry": 20.0}
OFFSETS_S = {"camera": 0.004, "sonar": 0.007, "imu": 0.001, "dvl": 0.002, "altitude": 0.003, "pressure": 0.005,
             "command": 0.0, "odometry": 0.0}
TOPICS = {"camera": "/bluerov2/left/image_color", "sonar": "/bluerov2/fls/image", "imu": "/bluerov2/imu",
          "dvl": "/bluerov2/dvl_sim", "altitude": "/bluerov2/altitude", "pressure": "/bluerov2/pressure",
          "command": "/bluerov2/setpoint/pwm", "odometry": "/bluerov2/odometry"}
TYPES = {"camera": "sensor_msgs/msg/Image", "sonar": "sensor_msgs/msg/Image", "imu": "sensor_msgs/msg/Imu",
         "dvl": "stonefish_ros/msg/DVL", "altitude": "sensor_msgs/msg/Range",
         "pressure": "sensor_msgs/msg/FluidPressure", "command": "std_msgs/msg/Float64MultiArray",
         "odometry": "nav_msgs/msg/Odometry"}


def _values(stream: str, i: int, rng: np.random.Generator):
    """Deterministic synthetic payload of message ``i`` of ``stream`` (what the test expects back)."""
    if stream == "camera":
        return rng.integers(0, 256, (*IMAGE_HW, 3), dtype=np.uint8)
    if stream == "sonar":
        return rng.integers(0, 256, SONAR_BINS_BEAMS, dtype=np.uint8)
    if stream == "imu":
        q = rng.normal(size=4)
        return {"gyro": rng.normal(size=3), "accel": rng.normal(size=3) + [0, 0, 9.81], "quat": q / np.linalg.norm(q)}
    if stream == "dvl":
        return {"velocity": rng.normal(0, 0.3, 3), "altitude": float(rng.uniform(0.5, 3.0)), "valid": i % 7 != 3}
    if stream == "altitude":
        return float(rng.uniform(0.5, 3.0))
    if stream == "pressure":
        return float(rng.uniform(1e4, 3e4))
    if stream == "command":
        return rng.uniform(-1, 1, 8)
    q = rng.normal(size=4)
    return {"position": rng.normal(size=3), "quat": q / np.linalg.norm(q), "linear": rng.normal(size=3),
            "angular": rng.normal(size=3)}


def _message(ts, stream: str, stamp: float, value, ros1: bool):
    T = ts.types
    sec = int(np.floor(stamp))
    header = T["std_msgs/msg/Header"](
        **({"seq": 0} if ros1 else {}), stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=int(round((stamp - sec) * 1e9))),
        frame_id="bluerov2")
    vec = T["geometry_msgs/msg/Vector3"]

    def quat(q):
        return T["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0])

    if stream in ("camera", "sonar"):
        img = np.asarray(value)
        h, w = img.shape[:2]
        channels = 3 if img.ndim == 3 else 1
        return T["sensor_msgs/msg/Image"](header=header, height=h, width=w, encoding="rgb8" if channels == 3 else "mono8",
                                          is_bigendian=0, step=w * channels, data=img.reshape(-1).copy())
    if stream == "imu":
        return T["sensor_msgs/msg/Imu"](
            header=header, orientation=quat(value["quat"]), orientation_covariance=np.zeros(9),
            angular_velocity=vec(*value["gyro"]), angular_velocity_covariance=np.zeros(9),
            linear_acceleration=vec(*value["accel"]), linear_acceleration_covariance=np.zeros(9))
    if stream == "dvl":
        cov = np.zeros(9) if value["valid"] else np.full(9, -1.0)
        return T["stonefish_ros/msg/DVL"](header=header, velocity=vec(*value["velocity"]), velocity_covariance=cov,
                                          altitude=value["altitude"], beams=[])
    if stream == "altitude":
        return T["sensor_msgs/msg/Range"](header=header, radiation_type=1, field_of_view=0.1, min_range=0.1,
                                          max_range=50.0, range=value)
    if stream == "pressure":
        return T["sensor_msgs/msg/FluidPressure"](header=header, fluid_pressure=value, variance=0.0)
    if stream == "command":
        layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
        return T["std_msgs/msg/Float64MultiArray"](layout=layout, data=np.asarray(value, float))
    pose = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](*value["position"]), orientation=quat(value["quat"]))
    twist = T["geometry_msgs/msg/Twist"](linear=vec(*value["linear"]), angular=vec(*value["angular"]))
    return T["nav_msgs/msg/Odometry"](
        header=header, child_frame_id="base_link",
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))


def write_bag(path: Path, ros1: bool, duration: float = 2.0, omit: tuple[str, ...] = (),
              gap: tuple[str, float, float] | None = None, seed: int = 0,
              header_time: Callable[[str, int, float], float] | None = None,
              edit: Callable[[str, int, Any], Any] | None = None) -> dict:
    """Write a real bag of every Stonefish BlueROV2 stream; returns {stream: (stamps, values)}.

    ``gap`` = (stream, start, end) drops that stream's messages in [start, end) s after the bag start.
    ``header_time(stream, i, t)`` gives the header stamp (s after the bag start) of message ``i``
    recorded at ``t`` (a faulty sensor clock; the record time, i.e. the arrival order, stays ``t``).
    ``edit(stream, i, value)`` returns the payload to write instead of ``value`` (a faulty reading).
    The returned stamps are the header stamps.
    """
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import Writer as Writer2

    from aquajepa.data.rosbag import stonefish_typestore

    ts = stonefish_typestore(ros1=ros1)
    rng = np.random.default_rng(seed)
    expected: dict = {}
    writer = Writer1(path) if ros1 else Writer2(path, version=9)
    with writer:
        for stream, rate in RATES_HZ.items():
            if stream in omit:
                continue
            conn = writer.add_connection(TOPICS[stream], TYPES[stream], typestore=ts)
            stamps, values = [], []
            for i in range(int(duration * rate) + 1):
                rel = OFFSETS_S[stream] + i / rate
                if gap and gap[0] == stream and gap[1] <= rel < gap[2]:
                    continue
                value = _values(stream, i, rng)
                if edit is not None:
                    value = edit(stream, i, value)
                stamp = BAG_T0 + (rel if header_time is None else header_time(stream, i, rel))
                msg = _message(ts, stream, stamp, value, ros1)
                raw = ts.serialize_ros1(msg, TYPES[stream]) if ros1 else ts.serialize_cdr(msg, TYPES[stream])
                writer.write(conn, int(round((BAG_T0 + rel) * 1e9)) + 1000, raw)
                stamps.append(stamp)
                values.append(value)
            expected[stream] = (np.asarray(stamps), values)
    return expected


@pytest.fixture
def bag_writer():
    return write_bag
