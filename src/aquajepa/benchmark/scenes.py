"""The one reader of saved closed-loop episodes into a drawable scene, and the overview file format.

Every trajectory picture reads episodes through :func:`read_scene`: the benchmark's top-down plot
(:mod:`aquajepa.benchmark.plots`), the pipeline's overview files (:func:`write_trajectory_overviews`)
and the report's figures (:mod:`aquajepa.evaluation.report`). A scene is one scenario: its
world (rebuilt from the saved scenario, exactly what the simulator built), goal, start and every
controller's trajectory. How each picture draws a box obstacle is still its own (see
:func:`overview_obstacle`); the scene holds the simulator's obstacles themselves.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from aquajepa.atomic import atomic_write_json
from aquajepa.benchmark.shards import SHARDS_DIR, scenario_id_of, shard_name
from aquajepa.benchmark.studies import ENSEMBLE_SEED
from aquajepa.facts import SUCCESS_RADIUS


@dataclass
class Scene:
    """One scenario's saved episodes.

    ``episodes``: label (``method`` for ensembles and reactive, else ``method/seedS``) -> the
    episode's trajectory arrays (``position`` (T+1, 3) world m, ``goal`` (3,), ...; see
    :func:`aquajepa.control.rollout.run_episodes`), in the order the files were given.
    ``scenario`` is None when no file carries ``scenario_json`` (then ``obstacles`` is empty).
    ``start``: the first position of the first episode; ``goal``: the first episode's goal.
    """

    scenario_id: str
    scenario: Any
    goal: np.ndarray
    start: np.ndarray
    episodes: dict[str, dict[str, np.ndarray]] = field(repr=False)
    obstacles: tuple = ()
    goal_radius: float = SUCCESS_RADIUS

    def positions(self) -> dict[str, np.ndarray]:
        """label -> (T+1, 3) world positions."""
        return {label: arrays["position"] for label, arrays in self.episodes.items()}


def episode_label(path: Path) -> str:
    """Controller label of an episode file ``.../<method>/seed<S>/<scenario>.npz``."""
    method, seed = path.parent.parent.name, int(path.parent.name.removeprefix("seed"))
    return method if seed == ENSEMBLE_SEED else f"{method}/seed{seed}"


def find_episodes(roots: Iterable[Path]) -> dict[str, dict[str, Path]]:
    """Episode files ``<root>/<method>/seed<S>/<scenario>.npz`` below each root (a study's ``shards``
    folder), grouped: scenario id -> {label: path}, files in sorted order per root."""
    episodes: dict[str, dict[str, Path]] = {}
    for root in roots:
        for path in sorted(Path(root).glob("*/seed*/*.npz")):
            episodes.setdefault(scenario_id_of(path.stem), {})[episode_label(path)] = path
    return episodes


def read_scene(files: Mapping[str, Path]) -> Scene:
    """The scene of one scenario's episode files (label -> path, all of the same scenario).

    Raises ValueError naming the file when one lacks ``position`` or ``goal``, or when none is given.
    """
    if not files:
        raise ValueError("no episode files to read")
    episodes: dict[str, dict[str, np.ndarray]] = {}
    for label, path in files.items():
        with np.load(path) as data:
            missing = [k for k in ("position", "goal") if k not in data.files]
            if missing:
                raise ValueError(f"{path}: missing array(s) {missing}")
            episodes[label] = {k: data[k] for k in data.files}
    return scene_of(episodes, scenario_id_of(next(iter(files.values())).stem))


def scene_of(episodes: Mapping[str, Mapping[str, np.ndarray]], scenario_id: str = "") -> Scene:
    """The scene of episodes already in memory (label -> trajectory arrays, e.g. an
    :class:`~aquajepa.control.rollout.EpisodeResult`'s); ``scenario_id`` is used when no episode
    carries ``scenario_json``."""
    arrays_of: dict[str, dict[str, np.ndarray]] = {label: dict(arrays) for label, arrays in episodes.items()}
    if not arrays_of:
        raise ValueError("no episodes to draw")
    scenario_json = next((str(a["scenario_json"]) for a in arrays_of.values() if "scenario_json" in a), None)
    scenario: Any = None
    obstacles: tuple[Any, ...] = ()
    if scenario_json is not None:
        from aquajepa.sim import Scenario, build_layout

        scenario = Scenario.from_dict(json.loads(scenario_json))
        obstacles = tuple(build_layout(scenario.layout, scenario.seed).obstacles)
    first = next(iter(arrays_of.values()))
    goal = np.asarray(first["goal"], dtype=float)
    return Scene(scenario_id=scenario.scenario_id if scenario is not None else scenario_id,
                 scenario=scenario, goal=goal.reshape(-1, goal.shape[-1])[0], start=first["position"][0],
                 episodes=arrays_of, obstacles=obstacles)


def study_scene(results_dir: str | Path, scenario_id: str) -> Scene:
    """The scene of ``scenario_id`` from a study's results directory (every controller that ran it).

    Raises ValueError if no controller has a trajectory of it.
    """
    root = Path(results_dir) / SHARDS_DIR
    files = {episode_label(p): p for p in sorted(root.glob(f"*/seed*/{shard_name(scenario_id)}.npz"))}
    if not files:
        raise ValueError(f"no trajectories of scenario {scenario_id!r} under {root}")
    return read_scene(files)


# ------------------------------------------------------------------------------ overview files
def overview_scenarios(scenario_ids: list[str]) -> list[str]:
    """The scenarios drawn in the report: replicate 0 of every (layout, regime) at its clearest water."""
    chosen: dict[tuple[str, str], str] = {}
    for sid in sorted(scenario_ids):
        layout, jerlov, regime, replicate = sid.split("/")
        if replicate == "r0" and (layout, regime) not in chosen:
            chosen[(layout, regime)] = sid  # sorted: the lowest Jerlov coefficient comes first
    return sorted(chosen.values())


def overview_obstacle(obstacle) -> list[float] | dict[str, Any]:
    """An obstacle as every trajectory picture draws it (world ENU, m): a cylinder
    ``[x, y, radius]``; a box ``{"center": [x, y], "size": [length, width], "yaw": rad}`` (its own
    length along its yaw, CCW), so a rotated wall is drawn as the wall it is."""
    if obstacle.kind == "cylinder":
        return [obstacle.x, obstacle.y, obstacle.size[0]]
    half_length, half_width = obstacle.size[:2]
    return {"center": [obstacle.x, obstacle.y], "size": [2 * half_length, 2 * half_width], "yaw": obstacle.yaw}


def scene_overview(scene: Scene, stride: int = 5) -> dict[str, Any]:
    """The overview file's content of a scene: goal, start, obstacles, every controller's (T, 3)
    path (every ``stride``-th sample and the last)."""
    return {"scenario_id": scene.scenario_id, "goal": scene.goal.tolist(), "start": scene.start.tolist(),
            "goal_radius": scene.goal_radius, "obstacles": [overview_obstacle(o) for o in scene.obstacles],
            "trajectories": {label: position[::stride].tolist() + [position[-1].tolist()]
                             for label, position in scene.positions().items()}}


def write_trajectory_overviews(shard_roots: list[Path], out_dir: Path, stride: int = 5) -> int:
    """Combine the episodes below ``shard_roots`` into the report's overview files, one JSON per
    scenario of :func:`overview_scenarios` (``out_dir/<scenario>.json``). Returns the number written."""
    episodes = find_episodes(shard_roots)
    if not episodes:
        return 0
    out_dir.mkdir(parents=True, exist_ok=True)
    chosen = overview_scenarios(list(episodes))
    for scenario_id in chosen:
        scene = read_scene(dict(sorted(episodes[scenario_id].items())))
        atomic_write_json(out_dir / f"{shard_name(scenario_id)}.json", scene_overview(scene, stride), indent=None)
    return len(chosen)
