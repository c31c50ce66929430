"""What the per-replan traces of a study say, per controller (issue 14 item 2).

Reads the traces that ``aquajepa benchmark ... --trace DIR`` wrote (``aquajepa.benchmark.trace``)
and prints one Markdown row per controller with the signs of the traps issue 14 describes:

- ``top share``: the mean, over episodes, of the share of replans that chose the episode's most
  chosen candidate; ``time-varying``: the share of replans that chose a ramp, pulse or braking
  pulse (scored on a sequence that is not constant);
- ``stuck``: episodes with a 10 s stretch (20 replans) in which the goal distance fell by less than
  0.25 m while the goal was more than 1 m away;
- ``at clip``: the share of replans with a residual component at its 0.20 m/s clip; ``|r_x|``:
  the mean absolute surge residual (m/s);
- ``|v_hat - v|``: the mean and 95th percentile of the absolute error (m/s, per axis) of the
  chosen candidate's prediction against the DVL at the next replan (both readings valid);
  ``z`` the same for heave alone; ``after loss``: the same error of the dead-reckoned estimate
  at the end of each DVL-loss window (the last replan without DVL against the first with it),
  and ``bias x`` its mean signed surge error (m/s; positive: the planner believed it was faster);
- ``near / J``: the mean share of the chosen candidate's cost that is the near-range (obstacle)
  term; ``J - J_hold``: how much cheaper the chosen candidate was than the best constant one;
- ``ended early``: episodes traced for fewer replans than the longest (an obstacle contact ends
  an episode); ``above``: the mean height (m) of the vehicle above the goal at the last replan
  of the episodes that ran to the end, and ``h<1, 3D>1``: those of them within 1 m of the goal
  horizontally but not in 3-D (a failure by height alone).

Usage::

    python benchmarks/trace_summary.py TRACE_DIR
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

RESIDUAL_CLIP = 0.20  # m/s, aquajepa.control.residual.RESIDUAL_CLIP
STUCK_REPLANS = 20  # 10 s at 2 Hz
STUCK_PROGRESS = 0.25  # m
TIME_VARYING = ("_ramp_", "_pulse_", "brake_pulse")


def stuck(distance: np.ndarray) -> bool:
    """Whether a 20-replan stretch gained < 0.25 m while > 1 m from the goal."""
    if len(distance) <= STUCK_REPLANS:
        return False
    gained = distance[:-STUCK_REPLANS] - distance[STUCK_REPLANS:]
    return bool(np.any((gained < STUCK_PROGRESS) & (distance[STUCK_REPLANS:] > 1.0)))


def episode_summary(trace: pd.DataFrame) -> dict:
    """One episode's figures (see the module docstring)."""
    axes = ["x", "y", "z"]
    measured_next = trace[[f"dvl_{a}" for a in axes]].shift(-1).to_numpy()
    pairs = (trace["dvl_valid"] & trace["dvl_valid"].shift(-1, fill_value=False)).to_numpy()
    predicted = trace[[f"v_hat_{a}" for a in axes]].to_numpy()
    error = np.abs(predicted - measured_next)[pairs]
    valid = trace["dvl_valid"].to_numpy()
    regained = np.flatnonzero(~valid[:-1] & valid[1:])  # last replan of a loss window
    after_loss = predicted[regained] - measured_next[regained]
    residual = trace[[f"residual_{a}" for a in axes]].abs().to_numpy()
    last = trace.iloc[-1]
    return {
        "controller": trace["controller"].iloc[0], "replans": len(trace),
        "top_share": trace["chosen"].value_counts().iloc[0] / len(trace),
        "time_varying": trace["chosen_name"].str.contains("|".join(TIME_VARYING)).mean(),
        "stuck": stuck(trace["goal_distance"].to_numpy()),
        "at_clip": (residual >= RESIDUAL_CLIP - 1e-3).any(axis=1).mean(),
        "residual_x": residual[:, 0].mean(), "errors": error, "after_loss": after_loss,
        "near_share": (trace["cost_near"] / trace["cost_total"]).mean(),
        "hold_gap": (trace["hold_cost_total"] - trace["cost_total"]).mean(),
        "above": -last["goal_z"], "horizontal": float(np.hypot(last["goal_x"], last["goal_y"])),
        "distance": last["goal_distance"],
    }


def summarize(trace_dir: Path) -> pd.DataFrame:
    """One row per controller of the traces under ``trace_dir``."""
    episodes = pd.DataFrame([episode_summary(pd.read_parquet(path))
                             for path in sorted(trace_dir.glob("*/seed*/*.parquet"))])
    if episodes.empty:
        raise SystemExit(f"error: no traces under {trace_dir}")
    full = episodes["replans"] == episodes["replans"].max()
    rows = []
    for controller, group in episodes.groupby("controller", sort=False):
        errors = np.concatenate(list(group["errors"]))
        after_loss = np.concatenate(list(group["after_loss"]))
        ran = group[full[group.index]]
        rows.append({
            "controller": controller, "episodes": len(group), "replans": int(group["replans"].sum()),
            "top share": group["top_share"].mean(), "time-varying": group["time_varying"].mean(),
            "stuck": int(group["stuck"].sum()), "at clip": group["at_clip"].mean(),
            "|r_x|": group["residual_x"].mean(), "|v_hat - v|": errors.mean(),
            "p95": np.quantile(errors, 0.95), "z": errors[:, 2].mean(),
            "after loss": np.abs(after_loss).mean(), "bias x": after_loss[:, 0].mean(),
            "near / J": group["near_share"].mean(), "J_hold - J": group["hold_gap"].mean(),
            "ended early": int((~full[group.index]).sum()), "above": ran["above"].mean(),
            "h<1, 3D>1": int(((ran["horizontal"] <= 1.0) & (ran["distance"] > 1.0)).sum()),
        })
    return pd.DataFrame(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("trace_dir", type=Path, help="the --trace directory of aquajepa benchmark")
    table = summarize(parser.parse_args().trace_dir)
    print("| " + " | ".join(table.columns) + " |")
    print("|" + "---|" * len(table.columns))
    for row in table.itertuples(index=False):
        cells = [f"{v:.3f}" if isinstance(v, float) else str(v) for v in row]
        print("| " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
