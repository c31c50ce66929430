"""ROS bag import: real ROS 1 and ROS 2 bags written with rosbags, resampled and checked value by value."""

from __future__ import annotations

import dataclasses
import re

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
    # Importing the same bags again skips them; a missing bag or --name for two bags fails with exit 2.
    again = runner.invoke(app, ["data", "import-bag", str(bags[0]), "--out", str(tmp_path / "s")])
    assert again.exit_code == 0 and "imported 0 episode(s)" in again.output
    missing = runner.invoke(app, ["data", "import-bag", str(tmp_path / "nope.bag"), "--out", str(tmp_path / "s")])
    _one_line_exit_2(missing, r"nope\.bag: no such bag")
    named = runner.invoke(app, ["data", "import-bag", *map(str, bags[:2]), "--name", "x", "--out", str(tmp_path / "s")])
    _one_line_exit_2(named, r"--name names one bag, got 2 bags")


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


def _one_line_exit_2(result, pattern):
    """The CLI refused with exit 2 and a single line matching ``pattern`` (no traceback)."""
    lines = result.output.strip().splitlines()
    assert result.exit_code == 2, result.output
    assert len(lines) == 1 and re.search(pattern, lines[0]), result.output


def test_stamps_must_not_go_back_in_arrival_order(tmp_path, bag_writer):
    runner = CliRunner()
    # Equal consecutive stamps are allowed: IMU message 10 repeats the stamp of message 9 (0.181 s);
    # the tick at 0.207 s holds the one that arrived last.
    tied = tmp_path / "tied"
    written = bag_writer(tied, ros1=False, header_time=lambda s, i, t: t - 0.02 if (s, i) == ("imu", 10) else t)
    assert import_bags([tied], tmp_path / "tied_store", _flu_map()) == ["tied"]
    ep = EpisodeStore.open(tmp_path / "tied_store").read_episode("tied")
    np.testing.assert_allclose(ep.proprio[2, 3:6], written["imu"][1][10]["gyro"], rtol=1e-6)

    # The IMU clock jumps back 0.3 s at 1 s (record times stay in order): refused, not sorted.
    jump = tmp_path / "jump.bag"
    bag_writer(jump, ros1=True, header_time=lambda s, i, t: t - 0.3 if s == "imu" and t >= 1.0 else t)
    result = runner.invoke(app, ["data", "import-bag", str(jump), "--out", str(tmp_path / "s")])
    _one_line_exit_2(result, r"jump\.bag: topic '/bluerov2/imu' \(imu\): stamp goes back 0\.280 s at t=1\.001 s "
                             r"\(message 50 on the topic, stamp 1700000000\.701 after 1700000000\.981\); stamps must "
                             r"not decrease in arrival order")
    assert not (tmp_path / "s").exists()

    # The whole clock restarts at 1.03 s: the first topic to go back (by arrival) is named; the
    # command topic has no header (bag time is used), so 6 other topics go back.
    reset = tmp_path / "reset"
    bag_writer(reset, ros1=False, header_time=lambda s, i, t: t - 1.03 if t >= 1.03 else t)
    with pytest.raises(BagImportError, match=r"topic '/bluerov2/imu' \(imu\): stamp goes back 1\.010 s at "
                                             r"t=1\.041 s \(message 52 on the topic.*; 6 other topic\(s\) go back too"):
        import_bags([reset], tmp_path / "s", _flu_map())
    assert not (tmp_path / "s").exists()


def _set(stream, index, field, value):
    """``edit`` hook for :func:`write_bag`: message ``index`` of ``stream`` gets ``field`` = ``value``."""
    def edit(s, i, payload):
        if (s, i) != (stream, index):
            return payload
        if field is None:
            return value
        payload = dict(payload)
        payload[field] = value
        return payload
    return edit


def test_non_unit_quaternions_are_rejected(tmp_path, bag_writer):
    written = bag_writer(tmp_path / "probe", ros1=False)
    q30 = written["imu"][1][30]["quat"]
    # Within | |q| - 1 | <= 1e-3 the attitude is accepted (float round-off of a unit quaternion).
    near = tmp_path / "near"
    bag_writer(near, ros1=False, edit=_set("imu", 30, "quat", q30 * (1 + 5e-4)))
    assert import_bags([near], tmp_path / "near_store", _flu_map()) == ["near"]
    cases = [("zero", "imu", 30, np.zeros(4), r"'/bluerov2/imu' \(sensor_msgs/msg/Imu\) as imu at t=0\.601 s "
              r"\(message 30 on the topic, stamp 1700000000\.601\): orientation quaternion \(w, x, y, z\) = "
              r"\(0\.0, 0\.0, 0\.0, 0\.0\) has norm 0\.000000, not 1 within 0\.001"),
             ("long", "imu", 30, q30 * 1.002, r"'/bluerov2/imu' .* at t=0\.601 s .*has norm 1\.002000, not 1"),
             ("odo", "odometry", 12, np.zeros(4), r"'/bluerov2/odometry' \(nav_msgs/msg/Odometry\) as odometry at "
              r"t=0\.600 s \(message 12 on the topic.*pose\.pose\.orientation quaternion .* has norm 0\.000000")]
    for name, stream, index, quat, pattern in cases:
        bag = tmp_path / name
        bag_writer(bag, ros1=False, edit=_set(stream, index, "quat", quat))
        with pytest.raises(BagImportError, match=pattern):
            import_bags([bag], tmp_path / "store", _flu_map())
    assert not (tmp_path / "store").exists()


@pytest.mark.parametrize("stream,index,field,value,pattern", [
    ("imu", 30, "gyro", np.array([0.1, np.nan, 0.2]),
     r"'/bluerov2/imu' \(sensor_msgs/msg/Imu\) as imu at t=0\.601 s .*: angular_velocity\.y is nan \(not finite\)"),
    ("pressure", 6, None, np.inf, r"'/bluerov2/pressure' .* as pressure at t=0\.605 s .*: fluid_pressure is inf"),
    ("command", 6, None, np.array([0, 0, 0, np.nan, 0, 0, 0, 0]),
     r"'/bluerov2/setpoint/pwm' .* as command at t=0\.600 s .*: data\[3\] is nan"),
    ("odometry", 12, "position", np.array([1.0, -np.inf, 0.0]),
     r"'/bluerov2/odometry' .* at t=0\.600 s .*: pose\.pose\.position\.y is -inf"),
], ids=["imu", "pressure", "command", "odometry"])
def test_non_finite_values_name_topic_field_and_time(tmp_path, bag_writer, stream, index, field, value, pattern):
    bag = tmp_path / "bad.bag"
    bag_writer(bag, ros1=True, edit=_set(stream, index, field, value))
    result = CliRunner().invoke(app, ["data", "import-bag", str(bag), "--out", str(tmp_path / "s")])
    _one_line_exit_2(result, r"bad\.bag: topic " + pattern)
    assert not (tmp_path / "s").exists()


def test_different_bag_under_a_stored_episode_name_is_refused(tmp_path, bag_writer):
    import json

    first, other = tmp_path / "a" / "run", tmp_path / "b" / "run"
    bag_writer(first, ros1=False, seed=0)
    bag_writer(other, ros1=False, seed=1)
    runner = CliRunner()
    store_path = tmp_path / "s"

    def run(*args):
        return runner.invoke(app, ["data", "import-bag", *map(str, args), "--out", str(store_path)])

    assert "imported 1 episode(s): run" in run(first).output
    episode_meta = store_path / "episodes" / "run" / "zarr.json"
    manifest, meta_before = (store_path / "manifest.json").read_text(), episode_meta.read_text()
    again = run(first)  # the same bag again: skipped, idempotent
    assert again.exit_code == 0 and "imported 0 episode(s)" in again.output

    refused = run(other)
    digest = r"sha256:[0-9a-f]{64}"
    _one_line_exit_2(refused, rf"{re.escape(str(other))}: episode 'run' in .* was imported from a different bag "
                              rf"\(({digest}), this bag ({digest})\); import this bag under another name "
                              r"\(--name NEW\) or into another --out, or delete .*episodes/run to replace it")
    stored, new = re.search(rf"\(({digest}), this bag ({digest})\)", refused.output).groups()
    assert stored != new and EpisodeStore.open(store_path).episode_attrs("run")["bag_digest"] == stored
    assert (store_path / "manifest.json").read_text() == manifest and episode_meta.read_text() == meta_before
    renamed = run(other, "--name", "run_b")
    assert renamed.exit_code == 0 and "imported 1 episode(s): run_b" in renamed.output
    assert EpisodeStore.open(store_path).validate() == []

    # An episode imported before digests were recorded is compared by its array checksums.
    meta = json.loads(episode_meta.read_text())
    del meta["attributes"]["bag_digest"]
    episode_meta.write_text(json.dumps(meta))
    assert "imported 0 episode(s)" in run(first).output
    _one_line_exit_2(run(other), r"episode 'run' .* different bag \(other content, this bag sha256:")
