"""``aquajepa deploy-bag``: the robot loop of docs/deploy.md on a real (tiny) ROS 2 bag."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
from deploy_fixtures import IMAGE, SONAR
from typer.testing import CliRunner

from aquajepa.cli import app
from aquajepa.data.rosbag import load_topic_map, read_bag, streams_to_episodes
from aquajepa.deploy import OnnxPlanner
from aquajepa.deploy.bag_loop import goal_in_body
from aquajepa.facts import REPLAN_EVERY

GOAL = "4,-2,-1"


@pytest.fixture(scope="module")
def bag_writer():
    """tests/data's bag builder, with the camera and sonar of the export (its own copy of the module)."""
    spec = importlib.util.spec_from_file_location("deploy_bag_builder", Path(__file__).parents[1] / "data" / "conftest.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.IMAGE_HW = IMAGE
    module.SONAR_BINS_BEAMS = (SONAR[1], SONAR[0])  # image rows = range bins, columns = beams
    return module.write_bag


def test_the_bag_loop_prints_the_planners_command_of_every_tick(exported, bag_writer, tmp_path):
    bag = tmp_path / "dive"
    bag_writer(bag, ros1=False, duration=1.5)
    result = CliRunner().invoke(app, ["deploy-bag", "--planner", str(exported), "--bag", str(bag), "--goal", GOAL])
    assert result.exit_code == 0, result.output
    lines = result.output.strip().splitlines()
    episode, = streams_to_episodes(read_bag(bag, load_topic_map()).streams, load_topic_map(), "dive")
    assert len(lines) == len(episode.time) == 15
    assert [("replan" in line) for line in lines] == [t % REPLAN_EVERY == 0 for t in range(15)]
    assert ["dvl=ok" in line for line in lines] == list(episode.dvl_valid)  # the bag's DVL drops out
    printed = np.array([[float(v) for v in line.split("u=[")[1].rstrip("]").split()] for line in lines])
    # The same as the planner driven by hand from the imported episode (what the loop is meant to do).
    planner = OnnxPlanner(exported)
    planner.reset()
    goal = np.array([float(v) for v in GOAL.split(",")])
    by_hand = [planner.act(episode.camera[t], episode.sonar[t], episode.proprio[t],
                           goal_in_body(goal, episode.privileged["position"][t], episode.privileged["quaternion"][t]),
                           bool(episode.dvl_valid[t])) for t in range(15)]
    np.testing.assert_allclose(printed, np.array(by_hand), atol=5e-4)  # printed with 3 decimals
    assert np.abs(printed).max() <= 0.45


def test_goal_in_body_rotates_into_the_vehicle_frame():
    yaw90 = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])  # body x points north (world +y)
    np.testing.assert_allclose(goal_in_body(np.array([0.0, 5.0, -1.0]), np.zeros(3), yaw90), [5.0, 0.0, -1.0],
                               atol=1e-12)


def test_bad_bags_and_folders_are_one_line_errors(exported, bag_writer, tmp_path):
    runner = CliRunner()
    bag = tmp_path / "no_odometry"
    bag_writer(bag, ros1=False, duration=1.0, omit=("odometry",))
    result = runner.invoke(app, ["deploy-bag", "--planner", str(exported), "--bag", str(bag), "--goal", GOAL])
    assert result.exit_code == 2 and len(result.output.strip().splitlines()) == 1
    assert "no odometry topic ('/bluerov2/odometry')" in result.output
    result = runner.invoke(app, ["deploy-bag", "--planner", str(tmp_path), "--bag", str(bag), "--goal", GOAL])
    assert result.exit_code == 2 and "manifest.json: not found" in result.output
    small = tmp_path / "small_camera"
    bag_writer.__globals__["IMAGE_HW"] = (6, 8)
    try:
        bag_writer(small, ros1=False, duration=1.0)
    finally:
        bag_writer.__globals__["IMAGE_HW"] = IMAGE
    result = runner.invoke(app, ["deploy-bag", "--planner", str(exported), "--bag", str(small), "--goal", GOAL])
    assert result.exit_code == 2 and len(result.output.strip().splitlines()) == 1
    assert "camera: expected shape (32, 40, 3), got (6, 8, 3)" in result.output
    result = runner.invoke(app, ["deploy-bag", "--planner", str(exported), "--bag", str(bag), "--goal", "1,2"])
    assert result.exit_code == 2 and result.output.strip() == "error: --goal '1,2': must be three comma-separated numbers (X,Y,Z in m)"
