"""Fail-closed schema checks: each broken episode is rejected with a message naming the cause."""

from __future__ import annotations

import numpy as np
import pytest

from aquajepa.data.schema import EpisodeRejected, validate_episode
from aquajepa.data.synthetic import synthetic_episode


def _episode():
    return synthetic_episode("ep-x", num_ticks=20, seed=3)


def test_valid_synthetic_episode_passes():
    validate_episode(_episode())


def test_nan_is_rejected_naming_array_and_tick():
    ep = _episode()
    ep.proprio[7, 4] = np.nan
    with pytest.raises(EpisodeRejected, match=r"'ep-x'.*NaN.*proprio at tick 7 at t=0\.700"):
        validate_episode(ep)


def test_infinite_privileged_value_is_rejected():
    ep = _episode()
    ep.privileged["position"][3, 0] = np.inf
    with pytest.raises(EpisodeRejected, match=r"privileged/position at tick 3"):
        validate_episode(ep)


def test_timestamp_going_backwards_is_rejected():
    ep = _episode()
    ep.stamps["imu"][9] = ep.stamps["imu"][8] - 0.01
    with pytest.raises(EpisodeRejected, match=r"non-monotonic timestamp in imu at tick 9"):
        validate_episode(ep)


def test_tick_time_going_backwards_is_rejected():
    ep = _episode()
    ep.time[5] = ep.time[4] - 0.05
    for stream in ep.stamps:
        ep.stamps[stream][5] = ep.time[5]
    with pytest.raises(EpisodeRejected, match=r"non-monotonic timestamp in time at tick 5"):
        validate_episode(ep)


def test_dropped_camera_frame_is_rejected_and_located():
    ep = _episode()
    keep = np.arange(20) != 6
    ep.camera = ep.camera[keep]
    ep.stamps["camera"] = ep.stamps["camera"][keep]
    with pytest.raises(EpisodeRejected, match=r"dropped camera sample near tick 6 \(t=0\.600 s\): 19 samples for 20"):
        validate_episode(ep)


def test_dropped_frame_without_stamp_change_is_rejected():
    ep = _episode()
    ep.sonar = ep.sonar[:-1]
    with pytest.raises(EpisodeRejected, match=r"sonar has 19 samples for 20 ticks"):
        validate_episode(ep)


def test_missing_stream_is_rejected():
    ep = _episode()
    del ep.stamps["dvl"]
    with pytest.raises(EpisodeRejected, match=r"missing stream timestamps \['dvl'\]"):
        validate_episode(ep)
    ep = _episode()
    ep.sonar = None
    with pytest.raises(EpisodeRejected, match=r"missing stream 'sonar'"):
        validate_episode(ep)


def test_out_of_schedule_sample_is_rejected():
    ep = _episode()
    ep.stamps["pressure"][12] = ep.time[12] - 0.08  # older than half a period: belongs to another slot
    with pytest.raises(EpisodeRejected, match=r"out-of-schedule pressure sample at tick 12"):
        validate_episode(ep)


def test_irregular_tick_spacing_is_rejected():
    ep = _episode()
    ep.time[10:] += 0.07
    for stream in ep.stamps:
        ep.stamps[stream][10:] += 0.07
    with pytest.raises(EpisodeRejected, match=r"out-of-schedule tick 10 .*spacing 0\.1700"):
        validate_episode(ep)


@pytest.mark.parametrize(("field", "value", "pattern"), [
    ("commands", 1.5, r"commands outside \[-1, 1\] at tick 2"),
    ("sonar", 1.2, r"sonar intensity outside \[0, 1\]"),
    ("mask", 0.5, r"mask values must be 0 or 1"),
])
def test_out_of_range_values_are_rejected(field, value, pattern):
    ep = _episode()
    getattr(ep, field)[2].flat[0] = value
    with pytest.raises(EpisodeRejected, match=pattern):
        validate_episode(ep)


def test_wrong_dtype_and_shape_are_rejected():
    ep = _episode()
    ep.camera = ep.camera.astype(np.float32)
    with pytest.raises(EpisodeRejected, match=r"camera has dtype float32, schema requires uint8"):
        validate_episode(ep)
    ep = _episode()
    ep.proprio = ep.proprio[:, :14]
    with pytest.raises(EpisodeRejected, match=r"proprio has shape \(20, 14\), schema requires \(T, 15\)"):
        validate_episode(ep)
