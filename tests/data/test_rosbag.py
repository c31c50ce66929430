"""ROS bag import: real ROS 1 and ROS 2 bags written with rosbags, resampled and checked value by value."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from typer.testing import CliRunner

from aquajepa.cli import app
from aquajepa.data.rosbag import (
    BagImportError,
    hold_indices,
    import_bags,
    load_topic_map,
    orientation_to_enu_flu,
    quaternion_rotate,
    world_vector_to_enu,
)
from aquajepa.data.store import EpisodeStore


def _flu_map(**overrides):
    return dataclasses.replace(load_topic_map(), frames="enu_flu", **overrides)


def _held(stamps, ticks):
    """Reference zero-order hold: newest message at or before each tick (a plain loop)."""
    return [max(i for i, s in enumerate(stamps) if s <= t + 1e-9) for t in ticks]


@pytest.mark.parametrize("ros1", [True, False], ids=["ros1", "ros2"])
def test_bag_import_matches_written_values(tmp_path, bag_writer, ros1):
    bag = tmp_path / ("run.bag" if ros1 else "run")
    written = bag_writer(bag, ros1=ros1, duration=2.0)
    ids = import_bags([bag], tmp_path / "store", _flu_map(), split="train")
    assert ids == ["run"]
    store = EpisodeStore.open(tmp_path / "store")
    assert store.validate() == []
    ep = store.read_episode("run")
    start = max(written[s][0][0] for s in ("camera", "sonar", "imu", "dvl", "altitude", "pressure", "command"))
    ticks = start + 0.1 * np.arange(ep.num_ticks)
    assert ep.num_ticks == 20
    np.testing.assert_allclose(ep.time, 0.1 * np.arange(20), atol=1e-12)

    def held(stream):
        stamps, values = written[stream]
        return stamps, [values[i] for i in _held(stamps, ticks)], _held(stamps, ticks)

    cam_stamps, cams, cam_idx = held("camera")
    np.testing.assert_array_equal(ep.camera, np.stack(cams))
    np.testing.assert_allclose(ep.stamps["camera"], cam_stamps[cam_idx] - start, atol=1e-6)
    _, sonars, _ = held("sonar")
    np.testing.assert_array_equal(ep.sonar, np.stack([s.T.astype(np.float32) / 255 for s in sonars]))
    _, imus, imu_idx = held("imu")
    np.testing.assert_allclose(ep.proprio[:, 3:6], [m["gyro"] for m in imus], rtol=1e-6)
    np.testing.assert_allclose(ep.proprio[:, 6:9], [m["accel"] for m in imus], rtol=1e-6)
    np.testing.assert_allclose(ep.proprio[:, 9:13], [m["quat"] * np.sign(m["quat"][0]) for m in imus], atol=1e-6)
    np.testing.assert_allclose(ep.stamps["imu"], written["imu"][0][imu_idx] - start, atol=1e-6)
    _, dvls, _ = held("dvl")
    _, altitudes, _ = held("altitude")
    valid = np.array([d["valid"] for d in dvls])
    assert (~valid).any() and valid.any()
    np.testing.assert_array_equal(ep.dvl_valid, valid)
    np.testing.assert_allclose(ep.proprio[:, 0:3], [d["velocity"] if d["valid"] else np.zeros(3) for d in dvls],
                               rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(ep.proprio[:, 14], np.where(valid, altitudes, 0.0), rtol=1e-6)
    _, pressures, _ = held("pressure")
    np.testing.assert_allclose(ep.proprio[:, 13], pressures, rtol=1e-6)
    _, commands, _ = held("command")
    np.testing.assert_allclose(ep.commands, np.stack(commands), rtol=1e-6)
    _, odometry, _ = held("odometry")
    np.testing.assert_allclose(ep.privileged["position"], [o["position"] for o in odometry])
    quats = np.array([o["quat"] * np.sign(o["quat"][0]) for o in odometry])
    np.testing.assert_allclose(ep.privileged["quaternion"], quats, atol=1e-12)
    np.testing.assert_allclose(ep.privileged["velocity"], quaternion_rotate(quats, np.array([o["linear"] for o in odometry])),
                               atol=1e-12)
    assert ep.attrs["source"] == "rosbag" and ep.attrs["scenario"]["bag"] == "run"


def test_bag_without_dvl_fails_closed_naming_the_topic(tmp_path, bag_writer):
    bag = tmp_path / "nodvl.bag"
    bag_writer(bag, ros1=True, omit=("dvl",))
    with pytest.raises(BagImportError, match=r"required topic '/bluerov2/dvl_sim' \(dvl\) is missing; the bag spans"):
        import_bags([bag], tmp_path / "store", _flu_map())
    assert not (tmp_path / "store").exists()


def test_gap_longer_than_tolerance_fails_naming_topic_and_time(tmp_path, bag_writer):
    good, gappy = tmp_path / "good", tmp_path / "gappy"
    bag_writer(good, ros1=False)
    bag_writer(gappy, ros1=False, gap=("imu", 0.8, 1.2))
    with pytest.raises(BagImportError, match=r"gappy:/bluerov2/imu'.*gap of 0\.420 s after t=0\.774 s"):
        import_bags([good, gappy], tmp_path / "store", _flu_map())
    assert not (tmp_path / "store").exists()  # the good bag of the same call is not written either
    # A wider tolerance accepts the same bag.
    assert import_bags([gappy], tmp_path / "store", _flu_map(tolerance_s=0.5)) == ["gappy"]


def test_hold_indices_rejects_stale_samples():
    stamps = np.array([0.0, 0.1, 0.2])
    np.testing.assert_array_equal(hold_indices(stamps, np.array([0.0, 0.15, 0.2]), 0.15, "/t", 0.0), [0, 1, 2])
    with pytest.raises(BagImportError, match=r"'/t': newest message at t=0\.400 s is 0\.200 s old"):
        hold_indices(stamps, np.array([0.1, 0.4]), 0.15, "/t", 0.0)
    with pytest.raises(BagImportError, match=r"'/t': no message at or before t=-0\.100 s"):
        hold_indices(stamps, np.array([-0.1]), 0.15, "/t", 0.0)


def test_ned_frd_conversion_to_enu_flu():
    # Vehicle level, nose to north: identity in NED/FRD, yaw +90 deg in ENU/FLU.
    q = orientation_to_enu_flu(np.array([1.0, 0.0, 0.0, 0.0]), "ned_frd")
    np.testing.assert_allclose(q, [np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)], atol=1e-12)
    # Nose to east (yaw +90 deg about NED down): ENU yaw 0.
    q_east = np.array([np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)])
    np.testing.assert_allclose(orientation_to_enu_flu(q_east, "ned_frd"), [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(world_vector_to_enu(np.array([1.0, 2.0, 3.0]), "ned_frd"), [2.0, 1.0, -3.0])
    # Body forward in FLU rotated by the converted attitude points north (ENU y).
    np.testing.assert_allclose(quaternion_rotate(q, np.array([1.0, 0.0, 0.0])), [0.0, 1.0, 0.0], atol=1e-12)


def test_topic_map_validation(tmp_path):
    default = load_topic_map()
    assert default.streams["dvl"]["topic"] == "/bluerov2/dvl_sim" and default.rate_hz == 10.0
    bad = tmp_path / "map.yaml"
    bad.write_text("streams:\n  camera: {topic: /c}\n")
    with pytest.raises(ValueError, match=r"streams \['sonar', 'imu', 'dvl', 'altitude', 'pressure', 'command'\] are required"):
        load_topic_map(bad)


def test_import_bag_cli(tmp_path, bag_writer):
    bags = [tmp_path / f"b{i}.bag" for i in range(3)]
    for i, bag in enumerate(bags):
        bag_writer(bag, ros1=True, seed=i)
    runner = CliRunner()
    result = runner.invoke(app, ["data", "import-bag", *map(str, bags), "--out", str(tmp_path / "s")])
    assert result.exit_code == 0, result.output
    assert "imported 3 episode(s)" in result.output
    store = EpisodeStore.open(tmp_path / "s")
    assert sorted(store.finished_ids()) == ["b0", "b1", "b2"]
    assert {len(v) for v in store.manifest["splits"].values()} == {1}
    # Importing the same bags again skips them; a missing bag fails with a non-zero exit.
    again = runner.invoke(app, ["data", "import-bag", str(bags[0]), "--out", str(tmp_path / "s")])
    assert again.exit_code == 0 and "imported 0 episode(s)" in again.output
    missing = runner.invoke(app, ["data", "import-bag", str(tmp_path / "nope.bag"), "--out", str(tmp_path / "s")])
    assert missing.exit_code != 0


def test_command_out_of_range_and_wrong_type_fail_closed(tmp_path, bag_writer):
    bag = tmp_path / "pwm.bag"
    bag_writer(bag, ros1=True)
    pwm_map = _flu_map()
    pwm_map.streams["command"]["offset"] = -0.9  # shifts commands beyond [-1, 1]
    with pytest.raises(BagImportError, match=r"commands outside \[-1, 1\]"):
        import_bags([bag], tmp_path / "store", pwm_map)
    swapped = _flu_map()
    swapped.streams["imu"] = {"topic": "/bluerov2/pressure"}  # FluidPressure where an Imu is expected
    with pytest.raises(BagImportError, match=r"'/bluerov2/pressure' \(sensor_msgs/msg/FluidPressure\)"):
        import_bags([bag], tmp_path / "store", swapped)
    assert not (tmp_path / "store").exists()
