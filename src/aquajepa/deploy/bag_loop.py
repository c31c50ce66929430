"""A robot loop on recorded sensors: a ROS 2 (or ROS 1) bag drives the exported planner.

The bag is read and resampled exactly as ``aquajepa data import-bag`` does (``data.rosbag``:
the topic map's topics, zero-order hold onto the 10 Hz grid, fail-closed on gaps and stale
messages, Stonefish NED/FRD -> ENU/FLU); each 10 Hz tick then goes through
:meth:`OnnxPlanner.act` as it would on the vehicle, and the command it would send is yielded.
The goal is a world (ENU) point; the bag's odometry gives the vehicle's pose to express it in
the body frame (on a vehicle the navigation stack does this). Imports no torch.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from aquajepa.deploy.manifest import DeployError
from aquajepa.deploy.planner import OnnxPlanner


@dataclass(frozen=True)
class BagStep:
    """One 10 Hz tick: time (s since the bag's first common stamp), the (8,) command, whether this
    tick replanned, the DVL lock and the goal displacement in the body frame (3,) m."""

    time: float
    command: np.ndarray
    replanned: bool
    dvl_valid: bool
    goal_body: np.ndarray


def goal_in_body(goal_world: np.ndarray, position: np.ndarray, quaternion_wxyz: np.ndarray) -> np.ndarray:
    """World (ENU) goal -> body (FLU) displacement (3,) m from position (3,) and attitude (4,) body -> world."""
    from aquajepa.sim.frames import quaternion_to_matrix

    rotation = np.asarray(quaternion_to_matrix(np.asarray(quaternion_wxyz, np.float64)[None])[0], np.float64)
    return np.asarray(rotation.T @ (np.asarray(goal_world, np.float64) - np.asarray(position, np.float64)))


def bag_commands(planner: OnnxPlanner, bag: str | os.PathLike[str], goal_world: Sequence[float],
                 topics: str | os.PathLike[str] | None = None, max_steps: int | None = None) -> Iterator[BagStep]:
    """Drive ``planner`` with the bag's sensors at 10 Hz and yield each tick's command.

    ``topics``: topic map YAML (default: the packaged Stonefish BlueROV2 map). Raises
    ``data.rosbag.BagImportError`` (a ValueError naming bag, topic and time) for a bag that the
    importer would refuse, and :class:`DeployError` for a bag without odometry or sensors whose
    sizes differ from the export's.
    """
    from aquajepa.data.rosbag import bag_episode_name, load_topic_map, read_bag, streams_to_episodes

    topic_map = load_topic_map(topics)
    contents = read_bag(bag, topic_map)
    (episode,) = streams_to_episodes(contents.streams, topic_map, bag_episode_name(bag), bag_digest=contents.digest)
    if episode.privileged is None:
        raise DeployError(f"{bag}: no odometry topic ({topic_map.streams['odometry']['topic']!r}); the loop needs "
                          "the vehicle's pose to express the goal in the body frame")
    goal = np.asarray(goal_world, np.float64)
    planner.reset(1)
    steps = len(episode.time) if max_steps is None else min(int(max_steps), len(episode.time))
    for t in range(steps):
        goal_body = goal_in_body(goal, episode.privileged["position"][t], episode.privileged["quaternion"][t])
        command = planner.act(episode.camera[t], episode.sonar[t], episode.proprio[t], goal_body,
                              bool(episode.dvl_valid[t]), mask=episode.mask[t])
        yield BagStep(float(episode.time[t]), command, planner.replanned, bool(episode.dvl_valid[t]), goal_body)


def format_step(step: BagStep) -> str:
    """One line: time, DVL lock, replan mark and the eight thruster commands."""
    command = " ".join(f"{v:+.3f}" for v in step.command)
    return (f"t={step.time:7.2f} s  dvl={'ok ' if step.dvl_valid else 'lost'}  "
            f"{'replan' if step.replanned else '      '}  u=[{command}]")
