"""The HTML report: contents, missing inputs, CLI exit codes, and loading in headless Chromium."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from aquajepa.cli import app
from aquajepa.evaluation.report import (
    ReportInputError,
    format_duration,
    format_timestamp,
    load_trajectory,
    run_status,
    write_report,
)
from aquajepa.evaluation.report_synthetic import (
    SEEDWISE_METHODS,
    synthetic_closed_loop,
    synthetic_prediction_metrics,
)

DRAWS = 300
TABLES = ("prediction", "sensor_interventions", "closed_loop", "paired_effects", "stratified",
          "stratified_paired_effects",
          "seedwise_family", "seedwise_paired_effects")
FIGURES = ("paired_final_error_differences", "final_error_by_visibility", "success_by_layout_and_regime",
           "seedwise_paired_final_error_differences", "trajectory_00_open_arc_r0", "trajectory_01_slalom")


def _make_run(root: Path, *, replicates: int = 1) -> Path:
    """A complete quick-preset-sized run directory (1 replicate per cell by default)."""
    run = root / "run"
    (run / "closed_loop" / "trajectories").mkdir(parents=True)
    (run / "prediction").mkdir()
    synthetic_closed_loop(replicates=replicates, method_offsets={"aquajepa_base": -0.2}).to_parquet(
        run / "closed_loop" / "ensemble.parquet")
    synthetic_closed_loop(methods=SEEDWISE_METHODS, seeds=(11, 22, 33), replicates=replicates, study="seedwise",
                          random=1).to_parquet(run / "closed_loop" / "seedwise.parquet")
    synthetic_prediction_metrics().to_csv(run / "prediction" / "metrics.csv", index=False)
    t = np.linspace(0.0, 1.0, 40)[:, None]
    path = np.hstack([12 * t, 4 * t**2, -2 + 0 * t])
    (run / "closed_loop" / "trajectories" / "open_arc_r0.json").write_text(json.dumps({
        "scenario_id": "open_arc/j0.10/nominal/r0", "goal": [12, 4, -2],
        "obstacles": [[5, 1, 0.8], {"center": [8, 3], "size": [1, 2]}],
        "trajectories": {"aquajepa_base": path.tolist(), "state_only": (path * 0.9).tolist()}}))
    np.savez(run / "closed_loop" / "trajectories" / "slalom.npz", goal=np.array([6.0, 6.0, -1.0]),
             obstacles=np.array([[3.0, 3.0, 0.5]]), traj_reactive=np.c_[6 * t, 5 * t, -1 + 0 * t])
    (run / "manifest.json").write_text(json.dumps({"config": {"preset": "quick", "replicates": replicates},
                                                   "versions": {"aquajepa": "0.1.0", "data": "abc123"}}))
    return run


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> Path:
    run = _make_run(tmp_path_factory.mktemp("report"))
    return write_report(run, n_draws=DRAWS, seed=3)


def test_report_has_every_table_figure_and_the_run_metadata(report):
    out = report.parent
    page = report.read_text()
    for name in TABLES:
        for suffix in ("csv", "md", "tex"):
            assert (out / "tables" / f"{name}.{suffix}").is_file(), (name, suffix)
        assert f'id="table-{name}"' in page
    for name in FIGURES:
        assert (out / "figures" / f"{name}.png").stat().st_size > 1000
        assert (out / "figures" / f"{name}.pdf").read_bytes().startswith(b"%PDF")
        assert f'id="figure-{name}"' in page
    assert page.count("<img ") == len(FIGURES)
    assert "Section missing" not in page
    assert '"preset": "quick"' in page.replace("&quot;", '"') and "abc123" in page
    # The paper's published numbers are next to the tables, with their source.
    assert page.count('<div class="paper">') == len(TABLES) - 1  # all but stratified_paired_effects
    assert "91/120" in page and "0.617" in page and "tab:closed-loop" in page
    assert "Does the reproduction reach the paper" in page


def test_claims_open_the_page_and_provenance_closes_it_folded(report):
    page = report.read_text()
    sections = re.findall(r'<section id="([^"]+)"', page)
    assert sections == ["claims", "prediction", "closed-loop", "seedwise", "calibration", "trajectories", "run"]
    claims_html = page[page.index('<section id="claims">'):page.index('<section id="prediction">')]
    assert all(f"<b>C{i}</b>" in claims_html for i in range(1, 7))
    data = pd.read_csv(report.parent / "tables" / "claims.csv")
    assert list(dict.fromkeys(data["claim"])) == [f"C{i}" for i in range(1, 7)]
    # One replicate per cell: every closed-loop claim is not estimable, with its reason; the three
    # seeds of the prediction metrics give the prediction claims intervals.
    by_claim = data.groupby("claim")["claim_verdict"].first()
    assert (by_claim[["C1", "C5", "C6"]] == "not estimable").all()
    assert data.loc[data["claim"] == "C1", "reason"].str.contains("fewer than 2 episodes").all()
    assert data.loc[data["claim"] == "C2", ["ci_low", "ci_high"]].notna().all().all()
    assert by_claim["C2"] in ("reproduced", "contradicted", "inconclusive")
    run_html = page[page.index('<section id="run">'):]
    assert run_html.count('<details class="provenance">') == 1 and "<details open" not in page
    assert "Report inputs" in run_html and "Report inputs" not in page[:page.index('<section id="run">')]


def test_provenance_names_the_real_run_its_status_and_readable_times(tmp_path):
    staged = tmp_path / "job" / ".stage" / "study-run"
    (staged / "prediction").mkdir(parents=True)
    synthetic_prediction_metrics(seeds=(11,)).to_parquet(staged / "prediction" / "metrics.parquet")
    (staged / "manifest.json").write_text(json.dumps({
        "preset": "smoke", "status": "running", "started": 1797315158.98, "finished": None,
        "jobs": {"collect": {"stage": "collect", "status": "run"}, "train/a": {"stage": "train", "status": "cached"},
                 "report": {"stage": "report", "status": "pending"}},
        "stages": {"train": {"jobs": 1, "run": 0, "cached": 1, "failed": 0, "wall_s": 588.2, "task_s": 3725.0}},
        "config": {"preset": "smoke"}, "versions": {"numpy": "2.4.6"}}))
    real = tmp_path / "runs" / "study-run"
    page = write_report(staged, n_draws=20, source_run_dir=real).read_text()
    assert f"Run directory <code>{real}</code>" in page and str(staged) not in page
    run_html = page[page.index('<section id="run">'):]
    assert "2026-12-15T06:12:38Z" in run_html and "9 min 48 s" in run_html and "1 h 02 min" in run_html
    assert ("running, report last: every job before the report finished (1 run, 1 cached, 1 pending)"
            in run_html)
    # Claims whose inputs are missing say so instead of vanishing.
    assert page.count("the run has no ensemble closed-loop study") >= 4
    assert "one training seed (11)" in page


def test_readable_durations_timestamps_and_statuses():
    assert [format_duration(s) for s in (4.21, 588.2, 3725.0, None)] == ["4.2 s", "9 min 48 s", "1 h 02 min", "—"]
    assert format_timestamp(0) == "1970-01-01T00:00:00Z" and format_timestamp(None) == "—"
    jobs = {"a": {"stage": "train", "status": "run"}, "b": {"stage": "train", "status": "failed"}}
    assert run_status({"status": "failed", "jobs": jobs}) == "failed (1 run, 1 failed)"
    assert run_status({"status": "running", "jobs": jobs}) == "running: an unfinished run (1 run, 1 failed)"
    assert run_status({}) == "not recorded"


def test_report_is_self_contained(report):
    page = report.read_text()
    sources = re.findall(r'<img [^>]*src="([^"]+)"', page)
    assert sources and all(s.startswith("data:image/png;base64,") for s in sources)
    assert not re.search(r"(src|href)=\"(https?:)?//", page)
    assert "<script" not in page and "<link" not in page and "@import" not in page


def test_one_replicate_per_cell_intervals_are_not_estimable_in_every_format(report):
    tables_dir, page = report.parent / "tables", report.read_text()
    interval_tables = ("paired_effects", "stratified_paired_effects", "seedwise_paired_effects")
    zero_width = re.compile(r"\[([+-]\d+\.\d+), \1\]")  # [x, x]
    for name in interval_tables:
        data = pd.read_csv(tables_dir / f"{name}.csv")
        assert data["delta_final_error"].notna().all()
        for bound in ("delta_final_error_low", "delta_final_error_high", "delta_success_low", "delta_success_high"):
            assert data[bound].isna().all(), (name, bound)
        assert not data["estimable"].any()
        markdown = (tables_dir / f"{name}.md").read_text()
        latex = (tables_dir / f"{name}.tex").read_text()
        assert "[n/e]" in markdown and "[n/e]" in latex, name
        assert not zero_width.search(markdown) and not zero_width.search(latex.replace("$", "")), name
    html_text = re.sub(r"<[^>]+>", " ", page)
    assert "[n/e]" in html_text and not zero_width.search(html_text)
    assert page.count("n/e = not estimable") == 1  # explained once, for both studies
    assert "not estimable (n/e)" in page  # the agreement check does not call a missing interval a verdict


@pytest.mark.skipif(shutil.which("chromium") is None, reason="Debian chromium is not installed")
def test_every_figure_loads_in_headless_chromium(report, tmp_path):
    # A copy of the page with a checker appended; the report itself carries no script.
    probe = tmp_path / "probe.html"
    checker = ("<script>window.addEventListener('load', () => {document.body.setAttribute('data-images',"
               "JSON.stringify([...document.images].map(i => [i.complete, i.naturalWidth, i.naturalHeight])));"
               "});</script>")
    probe.write_text(report.read_text().replace("</body>", checker + "</body>"))
    result = subprocess.run(
        ["chromium", "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--virtual-time-budget=5000", "--dump-dom", probe.as_uri()],
        capture_output=True, text=True, timeout=120, check=False)
    assert result.returncode == 0, result.stderr[-2000:]
    match = re.search(r'data-images="([^"]*)"', result.stdout)
    assert match, result.stdout[:500]
    images = json.loads(match.group(1).replace("&quot;", '"'))
    assert len(images) == len(FIGURES)
    for complete, width, height in images:
        assert complete and width > 100 and height > 100


def test_missing_inputs_become_clear_sections(tmp_path):
    run = tmp_path / "partial"
    (run / "prediction").mkdir(parents=True)
    synthetic_prediction_metrics(seeds=(11,)).to_parquet(run / "prediction" / "metrics.parquet")
    page = write_report(run, n_draws=50).read_text()
    assert "Section missing: closed_loop/ensemble.parquet not found" in page
    assert "Section missing: closed_loop/seedwise.parquet not found" in page
    assert "manifest.json not found" in page
    assert 'id="table-prediction"' in page and "<img " not in page


def test_no_inputs_raises_and_cli_exits_non_zero(tmp_path):
    (tmp_path / "manifest.json").write_text("{}")
    with pytest.raises(ReportInputError, match="no report inputs"):
        write_report(tmp_path)
    result = CliRunner().invoke(app, ["report", str(tmp_path)])
    assert result.exit_code == 2
    assert "no report inputs" in result.output
    assert not (tmp_path / "report").exists()
    assert CliRunner().invoke(app, ["report", str(tmp_path / "absent")]).exit_code == 2


def test_cli_writes_report_and_unpaired_input_fails_cleanly(tmp_path):
    run = tmp_path / "cli"
    (run / "closed_loop").mkdir(parents=True)
    records = synthetic_closed_loop(replicates=1)
    records.to_parquet(run / "closed_loop" / "ensemble.parquet")
    result = CliRunner().invoke(app, ["report", str(run), "--draws", "50"])
    assert result.exit_code == 0, result.output
    assert result.output.strip().endswith("report/index.html")
    first = (run / "report" / "index.html").read_text()

    unpaired = records.drop(records.index[(records["method"] == "recurrent")
                                          & (records["scenario_id"] == "north_slalom/j0.20/shifted/r0")])
    unpaired.to_parquet(run / "closed_loop" / "ensemble.parquet")
    result = CliRunner().invoke(app, ["report", str(run), "--draws", "50"])
    assert result.exit_code == 1
    assert "'recurrent' lacks" in result.output and "north_slalom/j0.20/shifted/r0" in result.output
    # The previous report is untouched and no build folder is left behind.
    assert (run / "report" / "index.html").read_text() == first
    assert not list(run.glob(".report-*"))


def test_trajectory_files_load_from_json_and_npz(tmp_path):
    run = _make_run(tmp_path)
    scene = load_trajectory(run / "closed_loop" / "trajectories" / "slalom.npz")
    assert list(scene["trajectories"]) == ["reactive"] and scene["trajectories"]["reactive"].shape == (40, 3)
    scene = load_trajectory(run / "closed_loop" / "trajectories" / "open_arc_r0.json")
    assert scene["scenario_id"] == "open_arc/j0.10/nominal/r0" and scene["goal_radius"] == 1.0
    bad = run / "closed_loop" / "trajectories" / "bad.json"
    bad.write_text(json.dumps({"goal": [0, 0, 0]}))
    with pytest.raises(ValueError, match=r"bad\.json: missing key\(s\) \['obstacles', 'trajectories'\]"):
        load_trajectory(bad)


def test_closed_loop_episode_trajectories_are_drawn_with_their_world(tmp_path):
    from aquajepa.sim import build_layout, factorial_scenarios

    run = tmp_path / "episodes"
    scenario = next(s for s in factorial_scenarios(replicates=1) if s.layout == "east_corridor")
    layout = build_layout(scenario.layout, scenario.seed)
    t = np.linspace(0.0, 1.0, 30)[:, None]
    start, goal = np.array(layout.start[:3]), np.array(layout.goal)
    for method, seed in (("aquajepa_base", -1), ("aquajepa_s", 11)):
        folder = run / "closed_loop" / "trajectories" / method / f"seed{seed}"
        folder.mkdir(parents=True)
        np.savez(folder / f"{scenario.scenario_id.replace('/', '__')}.npz", position=start + t * (goal - start),
                 goal=goal, scenario_json=json.dumps(scenario.to_dict()))
    stem = scenario.scenario_id.replace("/", "__")
    from aquajepa.evaluation.report import load_episode_trajectories

    scene = load_episode_trajectories(sorted((run / "closed_loop" / "trajectories").glob(f"*/seed*/{stem}.npz")))
    assert scene["scenario_id"] == scenario.scenario_id
    assert sorted(scene["trajectories"]) == ["aquajepa_base", "aquajepa_s/seed11"]
    assert len(scene["obstacles"]) == len(layout.obstacles) > 0
    out = tmp_path / "job-work"  # a pipeline job's folder: written in place
    index = write_report(run, out_dir=out, n_draws=20)
    assert index == out / "index.html"
    assert (out / "figures" / f"trajectory_00_{stem}.png").is_file()
    assert not (run / "report").exists()
    assert "Section missing: closed_loop/ensemble.parquet" in index.read_text()


def test_rewriting_replaces_a_report_symlink_without_touching_its_target(tmp_path):
    run = tmp_path / "linked"
    (run / "prediction").mkdir(parents=True)
    synthetic_prediction_metrics(seeds=(11,)).to_parquet(run / "prediction" / "metrics.parquet")
    artifact = tmp_path / "artifact"
    artifact.mkdir()
    (artifact / "index.html").write_text("pipeline's report")
    (run / "report").symlink_to(artifact)
    index = write_report(run, n_draws=20)
    assert not (run / "report").is_symlink() and "AquaJEPA reproduction report" in index.read_text()
    assert (artifact / "index.html").read_text() == "pipeline's report"
