"""Tables: values, and the CSV / Markdown / LaTeX (booktabs) renderings."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from aquajepa.evaluation import stats, tables
from aquajepa.evaluation.report_synthetic import (
    SEEDWISE_METHODS,
    synthetic_closed_loop,
    synthetic_prediction_metrics,
)

BASE = stats.BASE_METHOD


@pytest.fixture(scope="module")
def ensemble() -> pd.DataFrame:
    return stats.validate_records(synthetic_closed_loop(method_offsets={BASE: -0.2, "reactive": 0.6}))


def test_closed_loop_table_counts_and_paper_order(ensemble):
    table = tables.closed_loop_table(ensemble)
    assert list(table.display["Method"]) == ["Reactive", "State-only", "AquaJEPA-base", "Supervised dynamics",
                                             "Recurrent world model", "AquaJEPA-robust"]
    base = ensemble[ensemble["method"] == BASE]
    row = table.display.set_index("Method").loc["AquaJEPA-base"]
    assert row["Success"] == f"{base['success'].sum()}/120"
    assert row["Collision"] == f"{100 * base['collision'].mean():.1f}%"
    assert row["Final error ↓"] == f"{base['final_error'].mean():.3f}"
    assert table.data.set_index("method").loc[BASE, "final_error_mean"] == pytest.approx(base["final_error"].mean())


def test_paired_effects_table_formats_signed_intervals(ensemble):
    effects = stats.paired_effects(ensemble, BASE, ["reactive", "state_only"], n_draws=500)
    table = tables.paired_effects_table(effects)
    fe = effects.set_index(["comparator", "outcome"]).loc[("reactive", "final_error")]
    row = table.display.iloc[0]
    assert row["Comparator"] == "Reactive"
    assert row["Δ final error [95% CI]"] == f"{fe['estimate']:+.3f} [{fe['ci_low']:+.3f}, {fe['ci_high']:+.3f}]"
    assert row["W/T/L"] == f"{fe['wins']}/{fe['ties']}/{fe['losses']}"
    assert "500 cell-stratified" in table.caption
    assert table.data.loc[0, "delta_success"] == pytest.approx(
        effects.set_index(["comparator", "outcome"]).loc[("reactive", "success"), "estimate"])


def test_latex_is_booktabs_and_escaped(ensemble):
    effects = stats.paired_effects(ensemble, BASE, ["state_only"], n_draws=200)
    latex = tables.to_latex(tables.paired_effects_table(effects))
    lines = latex.splitlines()
    assert lines[0] == r"\begin{table}[t]" and lines[-1] == r"\end{table}"
    assert r"\begin{tabular}{lccc}" in latex
    assert latex.index(r"\toprule") < latex.index(r"\midrule") < latex.index(r"\bottomrule")
    assert r"$\Delta$ final error [95\% CI]" in latex
    assert r"\label{tab:paired-effects}" in latex
    body = lines[lines.index(r"\midrule") + 1]
    assert body.startswith("State-only & $-0.") and body.endswith(r"\\")
    assert "Δ" not in latex and "±" not in latex and "_" not in latex.replace(r"\_", "")


def test_latex_escape_rules():
    assert tables.latex_escape("a_b & 5% #1") == r"a\_b \& 5\% \#1"
    assert tables.latex_escape("+0.125 [+0.075, -0.010]") == "$+0.125$ [$+0.075$, $-0.010$]"
    assert tables.latex_escape("0.0030±0.0001") == r"0.0030$\pm$0.0001"
    assert tables.latex_escape("north-slalom 91/120 —") == "north-slalom 91/120 --"


def test_markdown_pipe_table_with_groups_and_bold():
    records = stats.validate_records(synthetic_closed_loop(methods=SEEDWISE_METHODS, seeds=(11, 22),
                                                           replicates=1, method_offsets={"aquajepa_c": -0.5}))
    table = tables.seedwise_family_table(records)
    markdown = tables.to_markdown(table)
    lines = markdown.splitlines()
    assert lines[2] == "| Method | Success | Final error ↓ | Collision |"
    assert lines[3] == "| :-- | --: | --: | --: |"
    assert lines[4].startswith("| *AquaJEPA family* |")
    assert any(line.startswith("| *Controls and non-JEPA baselines* |") for line in lines)
    # AquaJEPA-C has the lowest error by construction: its final error is bold.
    camera = next(line for line in lines if line.startswith("| AquaJEPA-C"))
    assert "| **" in camera
    latex = tables.to_latex(table)
    assert r"\multicolumn{4}{l}{\emph{AquaJEPA family}}" in latex and r"\addlinespace" in latex
    assert r"\textbf{" in latex
    assert table.data.set_index("method").loc[BASE, "n_episodes"] == 48


def test_write_table_writes_three_formats_and_csv_holds_numbers(tmp_path, ensemble):
    table = tables.closed_loop_table(ensemble)
    paths = tables.write_table(table, tmp_path / "tables")
    assert sorted(p.name for p in paths) == ["closed_loop.csv", "closed_loop.md", "closed_loop.tex"]
    back = pd.read_csv(tmp_path / "tables" / "closed_loop.csv")
    pd.testing.assert_frame_equal(back, table.data, check_dtype=False)
    assert not list((tmp_path / "tables").glob(".*"))  # no temporary files left


def test_prediction_table_mean_and_sample_std_across_seeds():
    metrics = synthetic_prediction_metrics(methods=("aquajepa_base", "mystery"), seeds=(11, 22, 33))
    nominal = (metrics["condition"] == "nominal") & (metrics["method"] == "aquajepa_base")
    metrics.loc[nominal, "velocity_mae"] = [0.001, 0.002, 0.003]
    table = tables.prediction_table(tables.validate_prediction_metrics(metrics))
    assert list(table.display["Method"]) == ["AquaJEPA-base", "mystery"]
    assert table.display.loc[0, "Velocity MAE ↓"] == "0.0020±0.0010"
    assert list(table.display.columns[:4]) == ["Method", "Velocity MAE ↓", "Sonar MAE ↓", "Action rank ↑"]
    one_seed = tables.prediction_table(metrics[metrics["seed"] == 11])
    assert "±" not in one_seed.display.loc[0, "Velocity MAE ↓"]


def test_intervention_table_rows_columns_and_gaps():
    metrics = synthetic_prediction_metrics(seeds=(11, 22))
    metrics = metrics[~((metrics["method"] == "wo_masks") & (metrics["condition"] == "dvl_absent"))]
    table = tables.intervention_table(metrics)
    assert list(table.display["Method"]) == ["AquaJEPA-robust", "robust w/o masks", "robust w/o modality dropout"]
    assert list(table.display.columns) == ["Method", "Nominal", "Camera absent", "Camera+DVL absent",
                                           "Sonar absent", "DVL absent"]
    assert table.display.loc[1, "DVL absent"] == tables.MISSING
    camera = metrics[(metrics["method"] == "wo_modality_dropout") & (metrics["condition"] == "camera_absent")]
    assert table.display.loc[2, "Camera absent"].startswith(f"{camera['velocity_mae'].mean():.4f}±")


def test_prediction_schema_errors():
    metrics = synthetic_prediction_metrics(seeds=(11,))
    with pytest.raises(ValueError, match=r"missing column\(s\) \['action_rank'\]"):
        tables.validate_prediction_metrics(metrics.drop(columns="action_rank"))
    with pytest.raises(ValueError, match="duplicate"):
        tables.validate_prediction_metrics(pd.concat([metrics, metrics.iloc[:1]]))


def test_stratified_table_groups_each_factor(ensemble):
    summary = stats.stratified_summary(ensemble, BASE, ["state_only"], n_draws=100)
    table = tables.stratified_table(summary)
    assert [label for label, _ in table.groups] == ["Layout", "Visibility (Jerlov)", "Dynamics"]
    assert list(table.display["Level"]) == ["open arc", "east corridor", "north slalom", "0.10", "0.15", "0.20",
                                            "0.25", "nominal", "shifted"]
    nominal = ensemble[(ensemble["regime"] == "nominal") & (ensemble["method"] == BASE)]
    assert table.display.loc[7, "AquaJEPA-base"].startswith(f"{nominal['success'].sum()}/60 (")


def test_stratified_effects_table_lists_every_level_and_comparator(ensemble):
    summary = stats.stratified_summary(ensemble, BASE, ["state_only", "reactive"], n_draws=100)
    table = tables.stratified_effects_table(summary)
    assert len(table.display) == 9 * 2
    row = summary[(summary["factor"] == "regime") & (summary["level"] == "shifted")
                  & (summary["method"] == "reactive")].iloc[0]
    shown = table.display[(table.display["Level"] == "shifted") & (table.display["Comparator"] == "Reactive")]
    assert shown.iloc[0]["Δ final error [95% CI]"] == tables.fmt_interval(
        row["delta_final_error"], row["delta_final_error_low"], row["delta_final_error_high"])
    assert BASE not in set(table.data["method"])


def test_interval_without_bounds_prints_not_estimable():
    assert tables.fmt_interval(1.046, np.nan, np.nan) == "+1.046 [n/e]"
    assert tables.fmt_interval(-0.189, -0.239, -0.140) == "-0.189 [-0.239, -0.140]"
    assert tables.latex_escape(tables.fmt_interval(1.046, np.nan, np.nan)) == "$+1.046$ [n/e]"
