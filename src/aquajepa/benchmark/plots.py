"""Pictures of a study's episodes: the top-down plot of one scenario (every controller's path,
obstacles, goal, success radius) and the video of one episode (camera, sonar, map)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from aquajepa.atomic import atomic_write
from aquajepa.benchmark.scenes import scene_of, study_scene
from aquajepa.facts import CONTROL_DT, SUCCESS_RADIUS, TRAINING_SEEDS


def _draw_obstacles(ax, obstacles) -> None:
    from matplotlib.patches import Circle, Polygon

    for ob in obstacles:
        if ob.kind == "cylinder":
            ax.add_patch(Circle((ob.x, ob.y), ob.size[0], color="0.45", zorder=2))
        else:
            hl, hw = ob.size
            c, s = math.cos(ob.yaw), math.sin(ob.yaw)
            corners = [(ob.x + c * dx - s * dy, ob.y + s * dx + c * dy)
                       for dx, dy in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))]
            ax.add_patch(Polygon(corners, closed=True, color="0.45", zorder=2))


def plot_scenario(results_dir: str | Path, scenario_id: str, path: str | Path) -> Path:
    """Write the top-down plot (PNG or PDF by suffix) of one scenario; returns ``path``.

    Obstacles come from the scenario's layout (``build_layout(layout, seed)``, exactly the world
    the simulator built); paths are the privileged positions saved with each episode.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    scene = study_scene(results_dir, scenario_id)
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    _draw_obstacles(ax, scene.obstacles)
    goal = scene.goal
    ax.add_patch(Circle(tuple(goal[:2]), SUCCESS_RADIUS, fill=False, ls="--", color="tab:green", zorder=3,
                        label=f"success radius {SUCCESS_RADIUS:g} m"))
    ax.plot(*goal[:2], marker="*", ms=14, color="tab:green", zorder=4, ls="none", label="goal")
    ax.plot(*scene.start[:2], marker="o", ms=7, color="k", zorder=4, ls="none", label="start")
    for label, traj in scene.episodes.items():
        final = float(traj["distance"][-1])
        ax.plot(traj["position"][:, 0], traj["position"][:, 1], lw=1.6, zorder=5,
                label=f"{label} ({final:.2f} m{', hit' if traj['collision'].any() else ''})")
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title(scenario_id, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    path = Path(path)
    suffix = path.suffix.lower().lstrip(".") or "png"
    if suffix not in ("png", "pdf", "svg"):
        raise ValueError(f"plot path {path} must end in .png, .pdf or .svg")
    atomic_write(path, lambda tmp: fig.savefig(tmp, format=suffix, dpi=150))
    plt.close(fig)
    return path


class FrameRecordingEnv:
    """Wraps a ``BatchedUnderwaterEnv`` and keeps environment ``index``'s camera and sonar whenever
    they are rendered (at every replan), with the time and position."""

    def __init__(self, env, index: int = 0) -> None:
        self.env, self.index = env, index
        self.frames: list[dict[str, Any]] = []

    def _keep(self, obs, info) -> None:
        if "camera" in obs:
            self.frames.append({"camera": obs["camera"][self.index].copy(), "sonar": obs["sonar"][self.index].copy(),
                                "time": float(info["time"][self.index]),
                                "position": np.asarray(info["position"][self.index], dtype=float).copy()})

    def reset(self):
        obs, info = self.env.reset()
        self._keep(obs, info)
        return obs, info

    def step(self, actions, observe: bool = True):
        out = self.env.step(actions, observe=observe)
        self._keep(out[0], out[4])
        return out

    def close(self) -> None:
        self.env.close()


def write_episode_video(frames: list[dict[str, Any]], trajectory: dict[str, np.ndarray], path: str | Path,
                        fps: float = 4.0) -> Path:
    """Animated GIF of camera, raw sonar (beams x range) and the top-down map, side by side.

    ``frames`` from :class:`FrameRecordingEnv` (one per replan), ``trajectory`` from the episode.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle
    from PIL import Image

    if not frames:
        raise ValueError("no frames to write")
    path = Path(path)
    if path.suffix.lower() != ".gif":
        raise ValueError(f"video path {path} must end in .gif")
    scene = scene_of({"episode": trajectory})
    positions, goal = trajectory["position"], trajectory["goal"]
    images = []
    fig, axes = plt.subplots(1, 3, figsize=(10.5, 3.4))
    for frame in frames:
        for ax in axes:
            ax.clear()
        axes[0].imshow(frame["camera"])
        axes[0].set_title(f"camera  t = {frame['time']:.1f} s", fontsize=9)
        axes[1].imshow(frame["sonar"].T, origin="lower", aspect="auto", cmap="magma", vmin=0, vmax=1)
        axes[1].set_title("sonar (beam port->starboard, range up)", fontsize=9)
        for ax in axes[:2]:
            ax.set_xticks([])
            ax.set_yticks([])
        _draw_obstacles(axes[2], scene.obstacles)
        axes[2].add_patch(Circle(tuple(goal[:2]), SUCCESS_RADIUS, fill=False, ls="--", color="tab:green"))
        axes[2].plot(positions[:, 0], positions[:, 1], color="0.8", lw=1)
        upto = positions[: int(round(frame["time"] / CONTROL_DT)) + 1]
        axes[2].plot(upto[:, 0], upto[:, 1], color="tab:blue", lw=1.6)
        axes[2].plot(*frame["position"][:2], marker="o", color="tab:blue")
        axes[2].plot(*goal[:2], marker="*", ms=12, color="tab:green")
        axes[2].set_aspect("equal")
        axes[2].set_title("map (x east, y north)", fontsize=9)
        fig.tight_layout()
        fig.canvas.draw()
        rgba = fig.canvas.buffer_rgba()  # type: ignore[attr-defined]  # pyplot's Agg canvas
        images.append(Image.fromarray(np.asarray(rgba)[..., :3].copy()))
    plt.close(fig)
    atomic_write(path, lambda tmp: images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                                                   duration=int(1000 / fps), loop=0))
    return path


def record_episode_video(models_dir: str | Path | None, study: str, method: str, scenario, path: str | Path,
                         seed: int = -1, image_size: tuple[int, int] | None = None,
                         seeds=None) -> Path:
    """Run one episode of one study controller on ``scenario`` and write its GIF (see
    :func:`write_episode_video`). ``seed`` -1 = the ensemble/reactive controller of the study."""
    from aquajepa.benchmark.runner import DEFAULT_IMAGE_SIZE
    from aquajepa.benchmark.studies import study_controllers
    from aquajepa.benchmark.workers import build_controller
    from aquajepa.control.candidates import PrimitiveBasis
    from aquajepa.control.rollout import load_checked_model, run_episodes
    from aquajepa.sim import BatchedUnderwaterEnv, SensorConfig

    if Path(path).suffix.lower() != ".gif":
        raise ValueError(f"video path {path} must end in .gif")
    specs = [s for s in study_controllers(models_dir, study, seeds or TRAINING_SEEDS, [method]) if s.seed == seed]
    if not specs:
        raise ValueError(f"the {study!r} study has no controller {method!r} with seed {seed}")
    models = {c: load_checked_model(c, method) for c in specs[0].checkpoints}
    if image_size is None:
        image_size = next(iter(models.values())).image_size if models else DEFAULT_IMAGE_SIZE
    controller = build_controller(specs[0], models, PrimitiveBasis.from_allocation())
    recorders = []

    def make_env(scenarios, sensors):
        recorders.append(FrameRecordingEnv(BatchedUnderwaterEnv(scenarios, sensors)))
        return recorders[-1]

    sensors = SensorConfig(image_height=image_size[0], image_width=image_size[1])
    (result,) = run_episodes(controller, [scenario], sensors, env_factory=make_env)
    return write_episode_video(recorders[0].frames, result.trajectory, path)
