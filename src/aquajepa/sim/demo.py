"""Pictures of the simulator: a contact sheet over water types and layouts, and a short episode GIF."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle, Polygon  # noqa: E402

from aquajepa.atomic import atomic_write  # noqa: E402
from aquajepa.facts import CONTROL_DT  # noqa: E402
from aquajepa.sim.env import UnderwaterEnv  # noqa: E402
from aquajepa.sim.frames import yaw_from_quaternion  # noqa: E402
from aquajepa.sim.scenarios import JERLOV_LEVELS, factorial_scenarios  # noqa: E402
from aquajepa.sim.scene import EVALUATION_LAYOUTS, Layout  # noqa: E402
from aquajepa.sim.sensors import SensorConfig  # noqa: E402
from aquajepa.sim.vehicle import wrench_to_command  # noqa: E402


def draw_sonar_fan(ax, image: np.ndarray, config: SensorConfig) -> None:
    """Draw a polar sonar image (beams, bins) as the fan it covers, sonar at the bottom."""
    beams, bins = image.shape
    bearing = np.radians(np.linspace(config.sonar_horizontal_fov / 2, -config.sonar_horizontal_fov / 2, beams + 1))
    rng = np.linspace(config.sonar_min_range, config.sonar_max_range, bins + 1)
    b, r = np.meshgrid(bearing, rng, indexing="ij")
    ax.pcolormesh(-r * np.sin(b), r * np.cos(b), image, cmap="copper", vmin=0.0, vmax=1.0, shading="flat")
    ax.set_aspect("equal")
    ax.set_facecolor("black")
    ax.set_xticks([])
    ax.set_yticks([])


def draw_layout(ax, layout: Layout, path: np.ndarray | None = None, success_radius: float = 1.0) -> None:
    """Top-down map: obstacles, start, goal with its success radius, and an optional path (T, 2+)."""
    for ob in layout.obstacles:
        if ob.kind == "cylinder":
            ax.add_patch(Circle((ob.x, ob.y), ob.size[0], color="0.35"))
        else:
            c, s = math.cos(ob.yaw), math.sin(ob.yaw)
            hx, hy = ob.size
            corners = [(ob.x + c * dx - s * dy, ob.y + s * dx + c * dy)
                       for dx, dy in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))]
            ax.add_patch(Polygon(corners, color="0.35"))
    ax.add_patch(Circle(layout.goal[:2], success_radius, fill=False, ls="--", color="tab:green"))
    ax.plot(*layout.goal[:2], marker="*", color="tab:green", ms=10)
    ax.plot(*layout.start[:2], marker="o", color="tab:blue")
    if path is not None:
        ax.plot(path[:, 0], path[:, 1], color="tab:orange", lw=1.5)
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)


def contact_sheet(out_path: Path, sensors: SensorConfig | None = None) -> Path:
    """Camera and sonar from the start pose of each evaluation layout at each Jerlov level."""
    sensors = sensors or SensorConfig()
    scenarios = factorial_scenarios(1)
    fig, axes = plt.subplots(2 * len(EVALUATION_LAYOUTS), len(JERLOV_LEVELS),
                             figsize=(3.0 * len(JERLOV_LEVELS), 2.6 * 2 * len(EVALUATION_LAYOUTS)))
    for i, layout in enumerate(EVALUATION_LAYOUTS):
        for j, jerlov in enumerate(JERLOV_LEVELS):
            scenario = next(s for s in scenarios if s.layout == layout and math.isclose(s.jerlov, jerlov)
                            and "/nominal/" in s.scenario_id)
            env = UnderwaterEnv(scenario, sensors)
            obs, _ = env.reset()
            env.close()
            cam_ax, sonar_ax = axes[2 * i, j], axes[2 * i + 1, j]
            cam_ax.imshow(obs["camera"])
            cam_ax.set_xticks([])
            cam_ax.set_yticks([])
            cam_ax.set_title(f"{layout}, Jerlov {jerlov:.2f}", fontsize=9)
            draw_sonar_fan(sonar_ax, obs["sonar"], sensors)
    fig.tight_layout()
    out_path = Path(out_path)  # format from the final name: the temporary's suffix is .tmp
    atomic_write(out_path, lambda tmp: fig.savefig(tmp, format=out_path.suffix[1:] or "png", dpi=90))
    plt.close(fig)
    return out_path


def _demo_command(time: float, heading_error: float) -> np.ndarray:
    """Scripted exploration for the demo: surge with a heading correction and a sway pulse."""
    yaw = float(np.clip(1.5 * heading_error, -0.6, 0.6))
    sway = 0.5 if 4.0 <= time < 5.5 else 0.0
    return wrench_to_command(np.array([0.45, sway, 0.0, 0.0, 0.0, yaw])) * 0.6


def episode_animation(out_path: Path, layout: str = "open_arc", jerlov: float = 0.15, seconds: float = 12.0,
                      sensors: SensorConfig | None = None) -> Path:
    """GIF of a short scripted episode: camera, sonar fan and the top-down map side by side."""
    from PIL import Image

    sensors = sensors or SensorConfig()
    scenario = next(s for s in factorial_scenarios(1) if s.layout == layout and math.isclose(s.jerlov, jerlov))
    env = UnderwaterEnv(scenario, sensors)
    obs, info = env.reset()
    path, frames = [info["position"]], []
    fig, (ax_cam, ax_sonar, ax_map) = plt.subplots(1, 3, figsize=(10.5, 3.4))
    for k in range(int(round(seconds / CONTROL_DT))):
        yaw = yaw_from_quaternion(info["quaternion"])
        d = info["goal"] - info["position"]
        err = (math.atan2(d[1], d[0]) - yaw + math.pi) % (2 * math.pi) - math.pi
        obs, _, _, _, info = env.step(_demo_command(info["time"], err), observe=k % 2 == 1)
        path.append(info["position"])
        if k % 2 == 1:
            for ax in (ax_cam, ax_sonar, ax_map):
                ax.clear()
            ax_cam.imshow(obs["camera"])
            ax_cam.set_axis_off()
            ax_cam.set_title(f"camera  t = {info['time']:.1f} s", fontsize=9)
            draw_sonar_fan(ax_sonar, obs["sonar"], sensors)
            ax_sonar.set_title("imaging sonar", fontsize=9)
            draw_layout(ax_map, env.layout, np.array(path))
            ax_map.set_title(f"map  (goal {info['distance_to_goal']:.1f} m)", fontsize=9)
            fig.canvas.draw()
            frames.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()))
    plt.close(fig)
    env.close()
    out_path = Path(out_path)
    atomic_write(out_path, lambda tmp: frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:],
                                                      duration=200, loop=0))
    return out_path
