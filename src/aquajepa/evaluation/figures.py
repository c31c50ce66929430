"""The paper's figures (matplotlib, Agg canvas, no pyplot state), each written as PNG and PDF.

Every function takes plain arrays or the frames from :mod:`aquajepa.evaluation.stats`, writes
``<stem>.png`` and ``<stem>.pdf`` and returns both paths. Figures are deterministic: dot jitter
is seeded and PDF creation dates are left out.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from aquajepa.atomic import atomic_write
from aquajepa.evaluation.stats import ordered_levels
from aquajepa.evaluation.tables import level_label, method_label

PNG_DPI = 150
_PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
            "#bcbd22", "#17becf")


# One colour per known method, the same in every figure; unknown methods take the rest in order.
KNOWN_METHOD_COLORS = {
    "aquajepa_base": "#d62728", "state_only": "#1f77b4", "supervised": "#2ca02c", "recurrent": "#ff7f0e",
    "aquajepa_robust": "#9467bd", "reactive": "#7f7f7f", "aquajepa_c": "#e377c2", "aquajepa_s": "#17becf",
    "supervised_nodrop": "#2ca02c", "recurrent_nodrop": "#ff7f0e",
}


def method_colors(methods: Sequence[str]) -> dict[str, str]:
    """A colour per method: fixed for known methods, the remaining palette for others in order."""
    spare = [c for c in _PALETTE if c not in KNOWN_METHOD_COLORS.values()] + list(_PALETTE)
    unknown = iter(spare * (len(methods) // len(spare) + 1))
    return {m: KNOWN_METHOD_COLORS[m] if m in KNOWN_METHOD_COLORS else next(unknown) for m in methods}


def save_figure(figure: Figure, stem: str | Path) -> list[Path]:
    """Write ``stem.png`` (150 dpi) and ``stem.pdf``; returns [png, pdf]."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(figure)
    # Not with_suffix: scenario stems such as "open_arc__j0.10__nominal__r0" contain dots.
    png, pdf = stem.parent / f"{stem.name}.png", stem.parent / f"{stem.name}.pdf"
    options = {"png": {"dpi": PNG_DPI, "metadata": {"Software": None}},
               "pdf": {"metadata": {"CreationDate": None, "Creator": None, "Producer": None}}}
    for path in (png, pdf):  # never a half-written figure under the final name
        fmt = path.suffix[1:]
        atomic_write(path, lambda tmp, fmt=fmt: figure.savefig(tmp, format=fmt, bbox_inches="tight", **options[fmt]))
    return [png, pdf]


def plot_paired_differences(differences: Mapping[str, np.ndarray], stem: str | Path,
                            hue: Mapping[str, np.ndarray] | None = None,
                            title: str = "Paired final-error differences (AquaJEPA-base minus comparator)",
                            ylabel: str = "Δ final error (m), below 0 favours base",
                            random: int = 0) -> list[Path]:
    """Box (interquartile range, median) plus every paired episode as a jittered dot.

    ``differences`` comparator -> (N,) base-minus-comparator final error (m); ``hue`` optional
    comparator -> (N,) group labels (e.g. training seed) that colour the dots.
    """
    if not differences:
        raise ValueError("no comparators to plot")
    names = list(differences)
    figure = Figure(figsize=(max(4.5, 1.3 * len(names) + 2.0), 4.2))
    axes = figure.subplots()
    data = [np.asarray(differences[n], dtype=float) for n in names]
    axes.boxplot(data, positions=np.arange(len(names)), widths=0.55, showfliers=False,
                 medianprops={"color": "black"}, boxprops={"color": "0.35"})
    rng = np.random.default_rng(random)
    legend_done: set = set()
    for i, (name, values) in enumerate(zip(names, data, strict=True)):
        jitter = rng.uniform(-0.18, 0.18, values.size)
        groups = np.asarray(hue[name]) if hue is not None and name in hue else None
        if groups is None:
            axes.scatter(i + jitter, values, s=9, alpha=0.6, color=_PALETTE[0], linewidths=0, zorder=3)
            continue
        for g, group in enumerate(ordered_levels("", groups.tolist())):
            chosen = groups == group
            label = None if group in legend_done else f"seed {group}"
            legend_done.add(group)
            axes.scatter(i + jitter[chosen], values[chosen], s=9, alpha=0.6, linewidths=0, zorder=3,
                         color=_PALETTE[g % len(_PALETTE)], label=label)
    if legend_done:
        axes.legend(fontsize=7, loc="best")
    axes.axhline(0.0, color="0.5", linewidth=0.8, linestyle="--")
    axes.set_xticks(np.arange(len(names)), [method_label(n) for n in names], rotation=20, ha="right",
                    fontsize=8)
    axes.set_ylabel(ylabel)
    axes.set_title(title, fontsize=9)
    axes.grid(axis="y", alpha=0.3)
    return save_figure(figure, stem)


def plot_level_means(means: pd.DataFrame, stem: str | Path, factor: str = "jerlov",
                     xlabel: str = "Visibility (Jerlov coefficient)", ylabel: str = "Mean final error (m)",
                     title: str = "Mean final error per visibility coefficient (paired-cell bootstrap 95% CI)"
                     ) -> list[Path]:
    """Lines of each method's mean per factor level with error bars.

    ``means``: :func:`aquajepa.evaluation.stats.level_means` output (method, level, mean,
    ci_low, ci_high).
    """
    if means.empty:
        raise ValueError("no level means to plot")
    methods = list(dict.fromkeys(means["method"]))
    levels = ordered_levels(factor, means["level"].tolist())
    colors = method_colors(methods)
    figure = Figure(figsize=(6.0, 4.2))
    axes = figure.subplots()
    x = np.arange(len(levels), dtype=float)
    offsets = np.linspace(-0.12, 0.12, len(methods)) if len(methods) > 1 else np.zeros(1)
    for offset, method in zip(offsets, methods, strict=True):
        rows = means[means["method"] == method].set_index("level").loc[levels]
        error = np.vstack([rows["mean"] - rows["ci_low"], rows["ci_high"] - rows["mean"]])
        axes.errorbar(x + offset, rows["mean"], yerr=error, marker="o", markersize=4, capsize=3,
                      linewidth=1.2, color=colors[method], label=method_label(method))
    axes.set_xticks(x, [level_label(factor, lv) for lv in levels])
    axes.set_xlabel(xlabel)
    axes.set_ylabel(ylabel)
    axes.set_title(title, fontsize=9)
    axes.grid(alpha=0.3)
    axes.legend(fontsize=7)
    return save_figure(figure, stem)


def plot_success_by_layout_and_regime(records: pd.DataFrame, methods: Sequence[str], stem: str | Path,
                                      title: str = "Success by layout and dynamics regime") -> list[Path]:
    """One panel per dynamics regime: grouped bars of success rate per layout and method, each
    bar labelled with its success count."""
    regimes = ordered_levels("regime", records["regime"].tolist())
    layouts = ordered_levels("layout", records["layout"].tolist())
    colors = method_colors(methods)
    figure = Figure(figsize=(max(6.0, 3.2 * len(regimes) + 1.0), 4.0))
    panels = np.atleast_1d(figure.subplots(1, len(regimes), sharey=True))
    width = 0.8 / max(len(methods), 1)
    for axes, regime in zip(panels, regimes, strict=True):
        for m, method in enumerate(methods):
            rates, counts = [], []
            for layout in layouts:
                cell = records[(records["regime"] == regime) & (records["layout"] == layout)
                               & (records["method"] == method)]
                rates.append(cell["success"].mean() if len(cell) else np.nan)
                counts.append(f"{int(cell['success'].sum())}/{len(cell)}")
            x = np.arange(len(layouts)) - 0.4 + width * (m + 0.5)
            bars = axes.bar(x, rates, width=width, color=colors[method], label=method_label(method))
            axes.bar_label(bars, counts, fontsize=5, rotation=90, padding=2)
        axes.set_xticks(np.arange(len(layouts)), [level_label("layout", lv) for lv in layouts], fontsize=8)
        axes.set_title(f"{regime} dynamics", fontsize=9)
        axes.set_ylim(0, 1.18)
        axes.grid(axis="y", alpha=0.3)
    panels[0].set_ylabel("Success rate")
    panels[-1].legend(fontsize=6, loc="upper right")
    figure.suptitle(title, fontsize=10)
    return save_figure(figure, stem)


def _draw_obstacle(axes: Axes, obstacle) -> None:
    """Obstacle top-down: (x, y, radius) or {"x","y","radius"} circle, or {"center": (x, y),
    "size": (width, height), "yaw": rad (optional, CCW)} box (m, world ENU)."""
    style = {"facecolor": "0.75", "edgecolor": "0.35", "linewidth": 0.8}
    if isinstance(obstacle, Mapping):
        if "radius" in obstacle:
            axes.add_patch(Circle((obstacle["x"], obstacle["y"]), obstacle["radius"], **style))
            return
        if "center" in obstacle and "size" in obstacle:
            (cx, cy), (w, h) = obstacle["center"][:2], obstacle["size"][:2]
            angle = float(np.degrees(obstacle.get("yaw", 0.0)))
            axes.add_patch(Rectangle((cx - w / 2, cy - h / 2), w, h, angle=angle, rotation_point="center",
                                     **style))
            return
        raise ValueError(f"obstacle needs x, y, radius or center, size; got keys {sorted(obstacle)}")
    x, y, radius = (float(v) for v in obstacle[:3])
    axes.add_patch(Circle((x, y), radius, **style))


def _trajectory_label(label: str) -> str:
    """``method`` or ``method/seedS`` (closed-loop episode labels) as a legend entry."""
    method, _, seed = label.partition("/seed")
    return f"{method_label(method)}, seed {seed}" if seed else method_label(method)


def plot_trajectory_overview(trajectories: Mapping[str, np.ndarray], obstacles: Sequence, goal: Sequence[float],
                             stem: str | Path, start: Sequence[float] | None = None,
                             goal_radius: float = 1.0, title: str = "Trajectory overview") -> list[Path]:
    """Top-down (x east, y north, m) paths of each method in one scenario.

    ``trajectories`` method (or ``method/seedS``) -> (T, 3) world positions; ``obstacles`` see :func:`_draw_obstacle`;
    ``goal`` (3,) world position drawn with its success radius ``goal_radius`` (m); ``start``
    optional (3,), else the first point of the first trajectory.
    """
    if not trajectories:
        raise ValueError("no trajectories to plot")
    figure = Figure(figsize=(5.5, 5.0))
    axes = figure.subplots()
    for obstacle in obstacles:
        _draw_obstacle(axes, obstacle)
    colors = method_colors(list(trajectories))
    for method, path in trajectories.items():
        path = np.asarray(path, dtype=float)
        if path.ndim != 2 or path.shape[1] < 2 or len(path) == 0:
            raise ValueError(f"trajectory of {method!r} must be (T, 3), got {path.shape}")
        axes.plot(path[:, 0], path[:, 1], color=colors[method], linewidth=1.3, label=_trajectory_label(method))
        axes.plot(path[-1, 0], path[-1, 1], marker="o", markersize=4, color=colors[method])
    start_point = np.asarray(start if start is not None else next(iter(trajectories.values()))[0], dtype=float)
    axes.plot(start_point[0], start_point[1], marker="s", color="black", markersize=6, label="start")
    axes.add_patch(Circle((goal[0], goal[1]), goal_radius, fill=False, edgecolor="green", linestyle="--"))
    axes.plot(goal[0], goal[1], marker="*", color="green", markersize=11, label="goal")
    axes.set_aspect("equal", adjustable="datalim")
    axes.autoscale_view()
    axes.set_xlabel("x east (m)")
    axes.set_ylabel("y north (m)")
    axes.set_title(title, fontsize=9)
    axes.grid(alpha=0.3)
    axes.legend(fontsize=7, loc="best")
    return save_figure(figure, stem)
