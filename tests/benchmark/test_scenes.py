"""The one scene reader: every trajectory picture (overview files, report, benchmark plot) reads the same scene."""

from __future__ import annotations

import json

import numpy as np
import pytest

from aquajepa.benchmark.scenes import (
    find_episodes,
    overview_obstacle,
    overview_scenarios,
    read_scene,
    study_scene,
    write_trajectory_overviews,
)
from aquajepa.evaluation.report import load_episode_trajectories
from aquajepa.facts import SUCCESS_RADIUS
from aquajepa.sim import build_layout, factorial_scenarios


@pytest.fixture(scope="module")
def corridor():
    return next(s for s in factorial_scenarios(replicates=1) if s.scenario_id == "east_corridor/j0.10/nominal/r0")


def _write_episodes(root, scenario, controllers=(("aquajepa_base", -1), ("aquajepa_s", 11))):
    layout = build_layout(scenario.layout, scenario.seed)
    start, goal = np.array(layout.start[:3]), np.array(layout.goal)
    t = np.linspace(0.0, 1.0, 31)[:, None]
    for offset, (method, seed) in enumerate(controllers):
        folder = root / "shards" / method / f"seed{seed}"
        folder.mkdir(parents=True)
        np.savez(folder / f"{scenario.scenario_id.replace('/', '__')}.npz", position=start + t * (goal - start) + offset,
                 goal=goal, scenario_json=json.dumps(scenario.to_dict()))
    return layout


def test_read_scene_rebuilds_the_world_and_keeps_every_controller(tmp_path, corridor):
    layout = _write_episodes(tmp_path, corridor)
    files = find_episodes([tmp_path / "shards"])[corridor.scenario_id]
    assert list(files) == ["aquajepa_base", "aquajepa_s/seed11"]
    scene = read_scene(files)
    assert scene.scenario_id == corridor.scenario_id and scene.scenario == corridor
    assert scene.obstacles == tuple(layout.obstacles) and len(scene.obstacles) > 0
    assert np.array_equal(scene.goal, layout.goal) and np.array_equal(scene.start, layout.start[:3])
    assert scene.goal_radius == SUCCESS_RADIUS
    assert scene.positions()["aquajepa_s/seed11"].shape == (31, 3)
    assert study_scene(tmp_path, corridor.scenario_id).episodes.keys() == scene.episodes.keys()
    with pytest.raises(ValueError, match="no trajectories of scenario 'open_arc/j0.10/nominal/r0'"):
        study_scene(tmp_path, "open_arc/j0.10/nominal/r0")


def test_overview_file_and_report_draw_the_scene_of_the_reader(tmp_path, corridor):
    layout = _write_episodes(tmp_path, corridor)
    assert write_trajectory_overviews([tmp_path / "shards"], tmp_path / "overviews", stride=10) == 1
    overview = json.loads((tmp_path / "overviews" / "east_corridor__j0.10__nominal__r0.json").read_text())
    assert overview["scenario_id"] == corridor.scenario_id and overview["goal_radius"] == SUCCESS_RADIUS
    assert overview["obstacles"] == [overview_obstacle(o) for o in layout.obstacles]
    assert len(overview["trajectories"]["aquajepa_base"]) == 4 + 1  # samples 0, 10, 20, 30 and the last
    report_scene = load_episode_trajectories(sorted((tmp_path / "shards").glob("*/seed*/*.npz")))
    assert report_scene["scenario_id"] == corridor.scenario_id
    assert list(report_scene["trajectories"]) == list(overview["trajectories"])
    assert len(report_scene["obstacles"]) == len(layout.obstacles)


def test_a_file_without_positions_is_named(tmp_path, corridor):
    folder = tmp_path / "shards" / "reactive" / "seed-1"
    folder.mkdir(parents=True)
    np.savez(folder / "open_arc__j0.10__nominal__r0.npz", goal=np.zeros(3))
    with pytest.raises(ValueError, match=r"open_arc__j0\.10__nominal__r0\.npz: missing array\(s\) \['position'\]"):
        study_scene(tmp_path, "open_arc/j0.10/nominal/r0")


def test_overview_scenarios_pick_replicate_zero_in_the_clearest_water():
    ids = [f"{layout}/j{j}/{regime}/r{r}" for layout in ("open_arc", "north_slalom") for j in ("0.25", "0.10")
           for regime in ("nominal", "shifted") for r in (1, 0)]
    assert overview_scenarios(ids) == ["north_slalom/j0.10/nominal/r0", "north_slalom/j0.10/shifted/r0",
                                       "open_arc/j0.10/nominal/r0", "open_arc/j0.10/shifted/r0"]


def test_walls_are_drawn_as_walls_in_every_picture(corridor):
    """The east corridor's walls (rotated boxes) reach the report's figure as boxes of their own
    length, width and yaw, never as their enclosing circles (issue 13)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle, Rectangle

    from aquajepa.evaluation.figures import _draw_obstacle

    layout = build_layout(corridor.layout, corridor.seed)
    walls = [o for o in layout.obstacles if o.kind == "box"]
    assert len(walls) == 2 and all(abs(w.yaw) > 0 for w in walls)  # jittered: rotated boxes
    for wall in walls:
        shape = overview_obstacle(wall)
        assert shape == {"center": [wall.x, wall.y], "size": [2 * wall.size[0], 2 * wall.size[1]], "yaw": wall.yaw}
        figure, axes = plt.subplots()
        _draw_obstacle(axes, json.loads(json.dumps(shape)))  # as read back from the overview file
        (patch,) = axes.patches
        assert isinstance(patch, Rectangle) and not isinstance(patch, Circle)
        assert patch.get_width() == pytest.approx(2 * wall.size[0])
        assert patch.get_height() == pytest.approx(2 * wall.size[1])
        assert patch.get_angle() == pytest.approx(np.degrees(wall.yaw))
        plt.close(figure)
