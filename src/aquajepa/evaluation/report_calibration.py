"""The report's "Benchmark calibration" section: the diagnostic controllers and the pre-registered
criteria (issue 13, docs/benchmark-calibration.md).

Reads ``RUN_DIR/closed_loop/calibration.parquet`` (or ``.csv``; the calibration study's
per-episode records, docs/interfaces.md, ``seabed_contact`` optional) and renders one table by
controller (blind, reactive, oracle: success overall / nominal / shifted and by layout, mean
final error, obstacle-collision and seabed-contact rates) and one of the criteria with their
PASS / FAIL from :func:`aquajepa.benchmark.calibration.evaluate_criteria`. The diagnostic
controllers are not methods of the paper: they live in a study of their own and never reach
the paper's tables. Without the file the section says the study was not run.
"""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import Any

import pandas as pd

from aquajepa.benchmark.calibration import NOT_RUN, PASS, evaluate_criteria, summarize
from aquajepa.evaluation import tables
from aquajepa.facts import EVALUATION_LAYOUTS, REGIMES

CALIBRATION_PATH = Path("closed_loop/calibration.parquet")
CONTROLLER_LABELS = {"blind": "Blind (floor)", "reactive": "Reactive", "oracle": "Oracle (ceiling)"}
PREREGISTERED_EPISODES = 120  # the criteria are stated on the 120 factorial scenarios


def _percent(value: float) -> str:
    return tables.MISSING if math.isnan(value) else f"{100 * value:.0f}%"


def _count(group: dict[str, Any] | None) -> str:
    if group is None:
        return tables.MISSING
    return f"{group['successes']}/{group['episodes']} ({_percent(group['success'])})"


def calibration_table(records: pd.DataFrame) -> tables.Table:
    """Success k/n (%) overall, per regime and per layout, mean final error, obstacle-collision and
    seabed-contact rates, one row per controller (:func:`~aquajepa.benchmark.calibration.summarize`)."""
    summary = summarize(records)
    layouts = [layout for layout in EVALUATION_LAYOUTS if any(f"layout={layout}" in s for s in summary.values())]
    groups = ["all", *(f"regime={r}" for r in REGIMES), *(f"layout={layout}" for layout in layouts)]
    labels = ["Success", *(r.capitalize() for r in REGIMES), *(tables.level_label("layout", x) for x in layouts)]
    data_rows, display_rows = [], []
    for method, by_group in summary.items():
        data: dict[str, Any] = {"method": method}
        display = {"Controller": CONTROLLER_LABELS.get(method, tables.method_label(method))}
        for key, label in zip(groups, labels, strict=True):
            group = by_group.get(key)
            name = key.split("=")[-1]
            data[f"{name}_successes"] = group["successes"] if group else 0
            data[f"{name}_episodes"] = group["episodes"] if group else 0
            display[label] = _count(group)
        overall = by_group["all"]
        data.update(final_error_mean=overall["final_error"], collision_rate=overall["collision"],
                    seabed_contact_rate=overall["seabed"])
        display.update({"Final error (m) ↓": tables.fmt(overall["final_error"], 2),
                        "Obstacle collision": _percent(overall["collision"]),
                        "Seabed contact": _percent(overall["seabed"])})
        data_rows.append(data)
        display_rows.append(display)
    return tables.Table(
        "calibration", "Benchmark calibration: the diagnostic controllers (not methods of the paper) by "
        "dynamics regime and layout; success k/n (%), obstacle collisions end the episode as a failure.",
        pd.DataFrame(data_rows), pd.DataFrame(display_rows))


def criteria_table(records: pd.DataFrame) -> tables.Table:
    """Each pre-registered criterion: rule, measured value, verdict (PASS / FAIL / not run)."""
    checks = evaluate_criteria(records)
    data = pd.DataFrame([{"criterion": c.id, "rule": c.rule, "measured": c.measured, "value": c.value,
                          "verdict": c.verdict} for c in checks])
    display = pd.DataFrame({"Criterion": [c.id for c in checks], "Rule": [c.rule for c in checks],
                            "Measured": [c.measured for c in checks], "Verdict": [c.verdict for c in checks]})
    bold = frozenset((row, 3) for row, c in enumerate(checks) if c.verdict not in (PASS, NOT_RUN))
    return tables.Table("calibration_criteria", "Pre-registered calibration criteria "
                        "(docs/benchmark-calibration.md), judged on this run's calibration episodes.",
                        data, display, bold=bold)


def calibration_section(ctx):
    """The "Benchmark calibration" section of the report (``ctx``: the report's build context)."""
    from aquajepa.evaluation.report import Section, _load_records

    section = Section("calibration", "Benchmark calibration (diagnostic controllers)")
    records = _load_records(ctx, CALIBRATION_PATH, "calibration")
    if records is None:
        section.blocks.append(
            f'<p class="note">Not run: {CALIBRATION_PATH} not found. The calibration study (the diagnostic '
            "controllers blind, reactive and oracle) was not part of this run; enable "
            "<code>closed_loop.calibration</code> in the preset or run "
            "<code>aquajepa benchmark --study calibration</code>.</p>")
        return section
    counts = records.groupby("method").size()
    scale = ("" if (counts >= PREREGISTERED_EPISODES).all() else
             f" This run has {', '.join(f'{n} {m}' for m, n in counts.items())} episodes: the verdicts are those "
             f"of these episodes, the criteria are stated on the {PREREGISTERED_EPISODES} factorial scenarios.")
    section.blocks.append(
        '<p class="note">' + html.escape(
            "Blind steers by the goal displacement alone (no sonar, no DVL feedback): a benchmark it passes does "
            "not test sensing or prediction. The oracle is the shared planner whose model is the simulator "
            "(exact rollouts of every candidate): the ceiling any world model can reach with this planner. "
            "Neither is a method of the paper; they appear in no other table." + scale) + "</p>")
    section.blocks.append(ctx.table(calibration_table(records)))
    section.blocks.append(ctx.table(criteria_table(records)))
    return section
