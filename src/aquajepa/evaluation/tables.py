"""The paper's tables from per-episode records and prediction metrics, as CSV, Markdown, LaTeX.

Each builder returns a :class:`Table`: ``data`` holds the numbers (written to CSV, one column
per quantity, no formatting) and ``display`` the formatted cells that Markdown, LaTeX (booktabs,
ready to paste; needs ``\\usepackage{booktabs}``) and the HTML report show.

Tables (file stems): ``prediction`` (Table II: five-step held-out prediction, nominal condition,
mean and sample std across seeds), ``sensor_interventions`` (Table III: velocity MAE under sensor
interventions), ``closed_loop`` (Table IV), ``paired_effects`` (Table V), ``stratified`` (the
stratified-results paragraph as a table), ``stratified_paired_effects`` (its paired effects per
factor level), ``seedwise_family`` (Table VI) and
``seedwise_paired_effects`` (its hierarchical paired effects, with the per-seed differences).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from aquajepa.atomic import atomic_write_text
from aquajepa.benchmark.studies import STUDIES
from aquajepa.evaluation.stats import (
    FACTORS,
    closed_loop_summary,
    ordered_levels,
    ordered_methods,
)

MISSING = "—"
NOT_ESTIMABLE = "n/e"  # an interval from fewer than two episodes per cell (stats.MIN_EPISODES_PER_CELL)

METHOD_LABELS = {
    "reactive": "Reactive",
    "state_only": "State-only",
    "aquajepa_base": "AquaJEPA-base",
    "aquajepa_c": "AquaJEPA-C (camera)",
    "aquajepa_s": "AquaJEPA-S (sonar)",
    "supervised": "Supervised dynamics",
    "recurrent": "Recurrent world model",
    "aquajepa_robust": "AquaJEPA-robust",
    "supervised_nodrop": "Supervised dynamics (no dropout)",
    "recurrent_nodrop": "Recurrent world model (no dropout)",
    "state_only_nodrop": "State-only (no DVL dropout)",
    "wo_ema": "w/o EMA target",
    "wo_margin": "w/o action margin",
    "wo_masks": "w/o explicit masks",
    "wo_modality_dropout": "w/o modality dropout",
}
ENSEMBLE_ORDER = STUDIES["ensemble"]  # table rows in the study's order
SEEDWISE_FAMILY = ("aquajepa_base", "aquajepa_c", "aquajepa_s")
SEEDWISE_CONTROLS = ("state_only", "supervised_nodrop", "recurrent_nodrop", "supervised", "recurrent")
PREDICTION_ORDER = ("state_only", "aquajepa_base", "aquajepa_c", "aquajepa_s", "supervised", "recurrent",
                    "aquajepa_robust", "wo_ema", "wo_margin", "wo_masks", "wo_modality_dropout")
INTERVENTION_METHODS = ("aquajepa_robust", "wo_masks", "wo_modality_dropout")
INTERVENTION_LABELS = {"aquajepa_robust": "AquaJEPA-robust", "wo_masks": "robust w/o masks",
                       "wo_modality_dropout": "robust w/o modality dropout"}
CONDITION_LABELS = {"nominal": "Nominal", "camera_absent": "Camera absent",
                    "camera_dvl_absent": "Camera+DVL absent", "sonar_absent": "Sonar absent",
                    "dvl_absent": "DVL absent"}
PREDICTION_METRICS = {  # column -> (label, decimals); the paper's three first
    "velocity_mae": ("Velocity MAE ↓", 4),
    "sonar_mae": ("Sonar MAE ↓", 4),
    "action_rank": ("Action rank ↑", 3),
    "latent_cosine_error": ("Latent cosine error ↓", 4),
    "no_action_gap": ("No-action gap ↑", 4),
}
PREDICTION_COLUMNS = ("method", "seed", "condition", *PREDICTION_METRICS)
FACTOR_LABELS = {"layout": "Layout", "jerlov": "Visibility (Jerlov)", "regime": "Dynamics"}


def method_label(method: str) -> str:
    """Human-readable method name as printed in the paper (raw name when unknown)."""
    return METHOD_LABELS.get(method, method)


def level_label(factor: str, level) -> str:
    """Printable factor level: Jerlov as 0.10, names with spaces."""
    if factor == "jerlov":
        return f"{float(level):.2f}"
    return str(level).replace("_", " ")


@dataclass(frozen=True)
class Table:
    """A paper table.

    ``name`` file stem; ``caption``; ``data`` numeric frame (CSV); ``display`` frame of strings
    (Markdown, LaTeX, HTML), first column = row label; ``groups`` (label, first display row) rows
    that open a labelled block; ``bold`` (row, column) display positions to emphasize.
    """

    name: str
    caption: str
    data: pd.DataFrame
    display: pd.DataFrame
    groups: tuple[tuple[str, int], ...] = ()
    bold: frozenset[tuple[int, int]] = field(default_factory=frozenset)


# --------------------------------------------------------------------------- formatting


def fmt(value: float, decimals: int = 3, signed: bool = False) -> str:
    """A number with fixed decimals (``+`` sign when ``signed``); NaN -> em dash."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return MISSING
    return f"{value:+.{decimals}f}" if signed else f"{value:.{decimals}f}"


def fmt_interval(estimate: float, low: float, high: float, decimals: int = 3) -> str:
    """``-0.189 [-0.239, -0.140]``, signed like the paper's paired-effect columns; NaN bounds (an
    interval that is not estimable, see ``stats.interval_estimable``) print as ``+1.046 [n/e]``,
    never as a zero-width interval."""
    if any(v is None or math.isnan(float(v)) for v in (low, high)):
        return f"{fmt(estimate, decimals, True)} [{NOT_ESTIMABLE}]"
    return (f"{fmt(estimate, decimals, True)} [{fmt(low, decimals, True)}, "
            f"{fmt(high, decimals, True)}]")


def fmt_mean_std(mean: float, std: float, decimals: int) -> str:
    """``0.0030±0.0001``; the ± part is left out when std is undefined (one seed)."""
    if math.isnan(std):
        return fmt(mean, decimals)
    return f"{fmt(mean, decimals)}±{fmt(std, decimals)}"


_LATEX_SPECIALS = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                   "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\^{}"}
_LATEX_SYMBOLS = {"Δ": r"$\Delta$", "↓": r"$\downarrow$", "↑": r"$\uparrow$", "±": r"$\pm$",
                  "≤": r"$\leq$", MISSING: "--"}
_SIGNED_NUMBER = re.compile(r"(?<![\w.])[+-]\d+(?:\.\d+)?")


def latex_escape(text: str) -> str:
    """Escape LaTeX specials, typeset signed numbers in math mode (true minus signs) and map the
    few unicode symbols the tables use."""
    out = "".join(_LATEX_SPECIALS.get(ch, ch) for ch in str(text))
    out = _SIGNED_NUMBER.sub(lambda m: f"${m.group(0)}$", out)
    for symbol, latex in _LATEX_SYMBOLS.items():
        out = out.replace(symbol, latex)
    return out


def to_markdown(table: Table) -> str:
    """GitHub-flavoured Markdown: caption line, pipe table, group rows in italics."""
    def cell(text: str, bold: bool) -> str:
        text = str(text).replace("|", r"\|")
        return f"**{text}**" if bold else text

    columns = list(table.display.columns)
    lines = [f"**{table.caption}**", "", "| " + " | ".join(columns) + " |",
             "| " + " | ".join([":--"] + ["--:"] * (len(columns) - 1)) + " |"]
    group_at = dict((row, label) for label, row in table.groups)
    for r, values in enumerate(table.display.itertuples(index=False)):
        if r in group_at:
            lines.append("| " + " | ".join([f"*{group_at[r]}*"] + [""] * (len(columns) - 1)) + " |")
        lines.append("| " + " | ".join(cell(v, (r, c) in table.bold) for c, v in enumerate(values)) + " |")
    return "\n".join(lines) + "\n"


def to_latex(table: Table) -> str:
    """A booktabs ``table`` environment (toprule/midrule/bottomrule, \\addlinespace between
    groups), label ``tab:<name>``; first column left-aligned, the rest centred."""
    columns = list(table.display.columns)
    spec = "l" + "c" * (len(columns) - 1)
    group_at = dict((row, label) for label, row in table.groups)
    lines = [r"\begin{table}[t]", rf"\caption{{{latex_escape(table.caption)}}}",
             rf"\label{{tab:{table.name.replace('_', '-')}}}", r"\centering", r"\small",
             rf"\begin{{tabular}}{{{spec}}}", r"\toprule",
             " & ".join(latex_escape(c) for c in columns) + r" \\", r"\midrule"]
    for r, values in enumerate(table.display.itertuples(index=False)):
        if r in group_at:
            if r > 0:
                lines.append(r"\addlinespace")
            lines.append(rf"\multicolumn{{{len(columns)}}}{{l}}{{\emph{{{latex_escape(group_at[r])}}}}} \\")
        cells = [latex_escape(v) for v in values]
        cells = [rf"\textbf{{{c}}}" if (r, i) in table.bold else c for i, c in enumerate(cells)]
        lines.append(" & ".join(cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def write_table(table: Table, directory: str | Path) -> list[Path]:
    """Write ``<name>.csv`` (numbers), ``<name>.md`` and ``<name>.tex``; returns the paths."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    outputs = {"csv": table.data.to_csv(index=False), "md": to_markdown(table), "tex": to_latex(table)}
    paths = []
    for suffix, text in outputs.items():
        path = directory / f"{table.name}.{suffix}"
        atomic_write_text(path, text)
        paths.append(path)
    return paths


# --------------------------------------------------------------------------- closed loop


def closed_loop_table(records: pd.DataFrame) -> Table:
    """Table IV: success k/n, collision %, mean final error, clearance, mean error, command TV."""
    methods = ordered_methods(records["method"].tolist(), ENSEMBLE_ORDER)
    data = closed_loop_summary(records, methods)
    display = pd.DataFrame({
        "Method": [method_label(m) for m in data["method"]],
        "Success": [f"{s}/{n}" for s, n in zip(data["successes"], data["n_episodes"], strict=True)],
        "Collision": [f"{100 * c:.1f}%" for c in data["collision_rate"]],
        "Final error ↓": [fmt(v) for v in data["final_error_mean"]],
        "Clearance ↑": [fmt(v) for v in data["min_clearance_mean"]],
    })
    for column, label in (("mean_error_mean", "Mean error ↓"), ("command_tv_mean", "Command TV ↓")):
        if column in data.columns:
            display[label] = [fmt(v) for v in data[column]]
    n = int(data["n_episodes"].max())
    return Table("closed_loop", f"Closed-loop results across {n} paired environments. Final error, "
                 "clearance and mean error are means in meters; collision is the percentage of episodes.",
                 data, display)


def paired_effects_table(effects: pd.DataFrame, name: str = "paired_effects",
                         caption: str | None = None) -> Table:
    """Table V from :func:`aquajepa.evaluation.stats.paired_effects` output: per comparator
    Δ final error [CI], W/T/L (final error), Δ success [CI]."""
    comparators = list(dict.fromkeys(effects["comparator"]))  # the order the caller chose
    wide = effects.set_index(["comparator", "outcome"])
    rows, display_rows = [], []
    for comparator in comparators:
        fe = wide.loc[(comparator, "final_error")]
        su = wide.loc[(comparator, "success")]
        rows.append({"comparator": comparator, "n_episodes": int(fe["n_episodes"]),
                     "n_seeds": int(fe["n_seeds"]),
                     "delta_final_error": fe["estimate"], "delta_final_error_low": fe["ci_low"],
                     "delta_final_error_high": fe["ci_high"], "wins": int(fe["wins"]),
                     "ties": int(fe["ties"]), "losses": int(fe["losses"]),
                     "delta_success": su["estimate"], "delta_success_low": su["ci_low"],
                     "delta_success_high": su["ci_high"], "estimable": bool(fe.get("estimable", not math.isnan(fe["ci_low"]))),
                     "bootstrap": fe["bootstrap"],
                     "n_draws": int(fe["n_draws"])})
        display_rows.append({
            "Comparator": method_label(comparator),
            "Δ final error [95% CI]": fmt_interval(fe["estimate"], fe["ci_low"], fe["ci_high"]),
            "W/T/L": f"{int(fe['wins'])}/{int(fe['ties'])}/{int(fe['losses'])}",
            "Δ success [95% CI]": fmt_interval(su["estimate"], su["ci_low"], su["ci_high"]),
        })
    data = pd.DataFrame(rows)
    if caption is None:
        first = effects.iloc[0]
        kind = "seed-wise hierarchical" if first["bootstrap"] == "hierarchical" else "cell-stratified"
        caption = (f"Paired closed-loop effects for AquaJEPA-base minus each comparator across "
                   f"{int(first['n_episodes'])} episodes. Final-error differences are in meters; negative "
                   f"is better. W/T/L counts lower/equal/higher final error for AquaJEPA-base. Success "
                   f"differences are paired proportions. Intervals use {int(first['n_draws']):,} {kind} "
                   f"paired bootstrap resamples.")
    return Table(name, caption, data, pd.DataFrame(display_rows))


def stratified_table(summary: pd.DataFrame, name: str = "stratified") -> Table:
    """The stratified paragraph as a table: per factor level, each method's successes (and mean
    final error in m), from :func:`aquajepa.evaluation.stats.stratified_summary`."""
    methods = list(dict.fromkeys(summary["method"]))  # the order the caller chose
    display_rows, groups = [], []
    for factor in [f for f in FACTORS if f in set(summary["factor"])]:
        groups.append((FACTOR_LABELS[factor], len(display_rows)))
        block = summary[summary["factor"] == factor]
        for level in ordered_levels(factor, block["level"].tolist()):
            at_level = block[block["level"] == level].set_index("method")
            row = {"Level": level_label(factor, level)}
            for method in methods:
                entry = at_level.loc[method]
                row[method_label(method)] = (f"{int(entry['successes'])}/{int(entry['n_episodes'])} "
                                             f"({fmt(entry['final_error_mean'])})")
            display_rows.append(row)
    caption = ("Stratified closed-loop results: successes per factor level (mean final error in m "
               "in parentheses), pooling the other two factors.")
    return Table(name, caption, summary.reset_index(drop=True), pd.DataFrame(display_rows),
                 groups=tuple(groups))


def stratified_effects_table(summary: pd.DataFrame, name: str = "stratified_paired_effects") -> Table:
    """Paired effects of base minus each comparator within each factor level (bootstrap over that
    level's cells), from :func:`aquajepa.evaluation.stats.stratified_summary`."""
    effects = summary[summary["delta_final_error"].notna()]
    display_rows, groups = [], []
    for factor in [f for f in FACTORS if f in set(effects["factor"])]:
        groups.append((FACTOR_LABELS[factor], len(display_rows)))
        block = effects[effects["factor"] == factor]
        for level in ordered_levels(factor, block["level"].tolist()):
            for _, row in block[block["level"] == level].iterrows():
                display_rows.append({
                    "Level": level_label(factor, level), "Comparator": method_label(row["method"]),
                    "Δ final error [95% CI]": fmt_interval(row["delta_final_error"], row["delta_final_error_low"],
                                                          row["delta_final_error_high"]),
                    "W/T/L": f"{int(row['wins'])}/{int(row['ties'])}/{int(row['losses'])}",
                    "Δ success [95% CI]": fmt_interval(row["delta_success"], row["delta_success_low"],
                                                      row["delta_success_high"]),
                })
    caption = ("Stratified paired effects, AquaJEPA-base minus each comparator within each factor level; "
               "intervals resample the paired episodes within the level's cells.")
    data = effects.drop(columns=["successes", "success_rate", "final_error_mean"]).reset_index(drop=True)
    return Table(name, caption, data, pd.DataFrame(display_rows), groups=tuple(groups))


def seedwise_family_table(records: pd.DataFrame) -> Table:
    """Table VI: per method over all seeds: successes, mean final error, collisions; AquaJEPA family
    and controls as labelled groups; bold marks the best family aggregate."""
    present = records["method"].tolist()
    family = ordered_methods([m for m in present if m in SEEDWISE_FAMILY], SEEDWISE_FAMILY)
    controls = ordered_methods([m for m in present if m not in SEEDWISE_FAMILY], SEEDWISE_CONTROLS)
    data = closed_loop_summary(records, family + controls)
    data.insert(1, "n_seeds", [records.loc[records["method"] == m, "seed"].nunique() for m in data["method"]])
    display = pd.DataFrame({
        "Method": [method_label(m) for m in data["method"]],
        "Success": [f"{s}/{n}" for s, n in zip(data["successes"], data["n_episodes"], strict=True)],
        "Final error ↓": [fmt(v) for v in data["final_error_mean"]],
        "Collision": [f"{c}/{n}" for c, n in zip(data["collisions"], data["n_episodes"], strict=True)],
    })
    bold = set()
    if family:
        bold.add((int(np.argmax(data["success_rate"].to_numpy()[:len(family)])), 1))
        bold.add((int(np.argmin(data["final_error_mean"].to_numpy()[:len(family)])), 2))
    groups = []
    if family:
        groups.append(("AquaJEPA family", 0))
    if controls:
        groups.append(("Controls and non-JEPA baselines", len(family)))
    seeds = sorted(records["seed"].unique().tolist())
    caption = (f"Single-checkpoint robustness across {len(seeds)} training seed(s) ({', '.join(map(str, seeds))}). "
               "Success and collision are counts; final error is the mean in meters. Bold marks the best "
               "AquaJEPA-family aggregate.")
    return Table("seedwise_family", caption, data, display, groups=tuple(groups), bold=frozenset(bold))


def seedwise_effects_table(effects: pd.DataFrame, per_seed: pd.DataFrame) -> Table:
    """Seed-wise paired effects (hierarchical intervals) plus one Δ final-error column per seed.

    ``per_seed``: :func:`aquajepa.evaluation.stats.per_seed_estimates` (comparators x seeds).
    """
    base = paired_effects_table(effects, name="seedwise_paired_effects")
    data, display = base.data.copy(), base.display.copy()
    for seed in per_seed.columns:
        values = [per_seed.loc[c, seed] for c in data["comparator"]]
        data[f"delta_final_error_seed_{seed}"] = values
        display[f"Δ final error, seed {seed}"] = [fmt(v, signed=True) for v in values]
    caption = base.caption + " Per-seed columns give the paired final-error difference within each seed."
    return Table(base.name, caption, data, display)


# --------------------------------------------------------------------------- prediction


def validate_prediction_metrics(metrics: pd.DataFrame, source: str = "prediction metrics") -> pd.DataFrame:
    """Check the prediction-metrics schema (one row per method, seed, condition)."""
    missing = [c for c in PREDICTION_COLUMNS if c not in metrics.columns]
    if missing:
        raise ValueError(f"{source}: missing column(s) {missing}; expected {list(PREDICTION_COLUMNS)}")
    if metrics.empty:
        raise ValueError(f"{source}: no rows")
    duplicated = metrics.duplicated(["method", "seed", "condition"], keep=False)
    if duplicated.any():
        rows = metrics.loc[duplicated, ["method", "seed", "condition"]].drop_duplicates().head(5)
        raise ValueError(f"{source}: duplicate (method, seed, condition) rows, e.g. {rows.to_dict('records')}")
    out = metrics.copy()
    out["method"] = out["method"].astype(str)
    out["condition"] = out["condition"].astype(str)
    return out


def _seed_aggregate(frame: pd.DataFrame, by: list[str], columns: Sequence[str]) -> pd.DataFrame:
    """Mean, sample std (ddof=1; NaN with one seed) and seed count of ``columns`` per group."""
    grouped = frame.groupby(by, sort=False)[list(columns)]
    mean = grouped.mean().add_suffix("_mean")
    std = grouped.std(ddof=1).add_suffix("_std")
    count = frame.groupby(by, sort=False)["seed"].nunique().rename("n_seeds")
    return pd.concat([mean, std, count], axis=1).reset_index()


def prediction_table(metrics: pd.DataFrame) -> Table:
    """Table II: five-step held-out prediction in the nominal condition, mean ± sample std across
    seeds, the paper's three columns first (velocity MAE m/s, sonar MAE, action rank)."""
    nominal = metrics[metrics["condition"] == "nominal"]
    if nominal.empty:
        raise ValueError("prediction metrics: no rows with condition 'nominal'")
    methods = ordered_methods(nominal["method"].tolist(), PREDICTION_ORDER)
    data = _seed_aggregate(nominal, ["method"], list(PREDICTION_METRICS)).set_index("method").loc[methods]
    data = data.reset_index()
    display = pd.DataFrame({"Method": [method_label(m) for m in methods]})
    for column, (label, decimals) in PREDICTION_METRICS.items():
        display[label] = [fmt_mean_std(m, s, decimals) for m, s in
                          zip(data[f"{column}_mean"], data[f"{column}_std"], strict=True)]
    seeds = int(data["n_seeds"].max())
    return Table("prediction", f"Five-step held-out prediction (mean ± standard deviation across {seeds} "
                 "seed(s)). Rank is the fraction of windows where the executed action has lower target "
                 "error than the zero action; “w/o” rows ablate AquaJEPA-robust.", data, display)


def intervention_table(metrics: pd.DataFrame, methods: Sequence[str] = INTERVENTION_METHODS) -> Table:
    """Table III: future-velocity MAE (m/s) under sensor interventions, mean ± sample std across
    seeds, for the robust configuration and its mask / modality-dropout ablations."""
    subset = metrics[metrics["method"].isin(methods)]
    if subset.empty:
        raise ValueError(f"prediction metrics: none of the methods {list(methods)} are present")
    present = ordered_methods(subset["method"].tolist(), methods)
    conditions = ordered_methods(subset["condition"].tolist(), tuple(CONDITION_LABELS))
    data = _seed_aggregate(subset, ["method", "condition"], ["velocity_mae"])
    lookup = data.set_index(["method", "condition"])
    display_rows = []
    for method in present:
        row = {"Method": INTERVENTION_LABELS.get(method, method_label(method))}
        for condition in conditions:
            key = (method, condition)
            row[CONDITION_LABELS.get(condition, condition)] = (
                fmt_mean_std(lookup.loc[key, "velocity_mae_mean"], lookup.loc[key, "velocity_mae_std"], 4)
                if key in lookup.index else MISSING)
        display_rows.append(row)
    return Table("sensor_interventions", "Future-velocity MAE under controlled sensor interventions "
                 "(mean ± standard deviation over model seeds). DVL dropout remains enabled during "
                 "training for all rows.", data, pd.DataFrame(display_rows))
