"""The report's "Benchmark calibration" section: rendered from a synthetic calibration study with
PASS and FAIL verdicts, kept out of the paper's tables, and a clear note when it was not run."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from aquajepa.evaluation.report import write_report
from aquajepa.evaluation.report_synthetic import scenario_table, synthetic_prediction_metrics


def _calibration_records() -> pd.DataFrame:
    """The 120 factorial scenarios x blind, reactive, oracle with chosen outcomes: blind 24/120
    (replicate 0), reactive 48/60 nominal and 12/60 shifted, oracle 60/60 nominal and 36/60
    shifted (C-oracle-shift fails); blind hits a pillar in every failed north-slalom episode."""
    scenarios = scenario_table(replicates=5)
    nominal = (scenarios["regime"] == "nominal").to_numpy()
    replicate = scenarios["replicate"].to_numpy()
    outcomes = {"blind": replicate == 0,
                "reactive": np.where(nominal, replicate < 4, replicate == 0),
                "oracle": np.where(nominal, True, replicate < 3)}
    frames = []
    for method, success in outcomes.items():
        frame = scenarios.copy()
        frame.insert(0, "seed", -1)
        frame.insert(0, "method", method)
        frame.insert(0, "study", "calibration")
        frame["success"] = success
        frame["final_error"] = np.where(success, 0.4, 3.0)
        frame["collision"] = (method == "blind") & ~success & (frame["layout"] == "north_slalom").to_numpy()
        frame["seabed_contact"] = (method == "oracle") & (replicate == 4)
        frame["min_clearance"] = np.where(frame["collision"], -0.01, 0.8)
        frames.append(frame)
    return pd.concat(frames, ignore_index=True)


def _run(root: Path, calibration: pd.DataFrame | None) -> Path:
    run = root / "run"
    (run / "prediction").mkdir(parents=True)
    synthetic_prediction_metrics().to_csv(run / "prediction" / "metrics.csv", index=False)
    if calibration is not None:
        (run / "closed_loop").mkdir()
        calibration.to_parquet(run / "closed_loop" / "calibration.parquet")
    return run


def _section(page: str) -> str:
    return page[page.index('<section id="calibration">'):].split("</section>")[0]


def test_the_calibration_section_shows_each_controller_and_each_verdict(tmp_path):
    index = write_report(_run(tmp_path, _calibration_records()), n_draws=50)
    section = _section(index.read_text())
    text = re.sub(r"<[^>]+>", " ", section)
    # One row per controller: overall, regime and layout success, final error, contact rates.
    assert re.search(r"Blind \(floor\)\s+24/120 \(20%\)\s+12/60 \(20%\)\s+12/60 \(20%\)", text)
    assert re.search(r"Reactive\s+60/120 \(50%\)\s+48/60 \(80%\)\s+12/60 \(20%\)", text)
    assert re.search(r"Oracle \(ceiling\)\s+96/120 \(80%\)\s+60/60 \(100%\)\s+36/60 \(60%\)", text)
    table = pd.read_csv(index.parent / "tables" / "calibration.csv")
    blind = table.set_index("method").loc["blind"]
    assert blind["north_slalom_successes"] == 8 and blind["north_slalom_episodes"] == 40
    assert blind["collision_rate"] == 32 / 120 and table.set_index("method").loc["oracle", "seabed_contact_rate"] == 0.2
    # The criteria with the verdicts of aquajepa.benchmark.calibration.
    criteria = pd.read_csv(index.parent / "tables" / "calibration_criteria.csv").set_index("criterion")["verdict"]
    assert criteria.to_dict() == {"C-blind": "PASS", "C-react-all": "PASS", "C-react-shift": "PASS",
                                  "C-oracle-nom": "PASS", "C-oracle-shift": "FAIL", "C-collision": "PASS"}
    assert re.search(r"C-oracle-shift\s+oracle shifted success &gt;= 70%\s+60.0% \(36/60\)\s+FAIL", text)
    assert text.count("PASS") == 5
    assert "the criteria are stated on" not in text  # 120 episodes each: the pre-registered scale


def test_a_smaller_calibration_run_says_its_scale(tmp_path):
    records = _calibration_records()
    records = records[(records["replicate"] == 0) & (records["method"] != "reactive")]
    section = _section(write_report(_run(tmp_path, records), n_draws=50).read_text())
    assert "This run has 24 blind, 24 oracle episodes" in section
    assert re.search(r"C-react-all.*?not run", re.sub(r"<[^>]+>", " ", section), re.S)


def test_without_the_calibration_study_the_section_says_not_run(tmp_path):
    page = write_report(_run(tmp_path, None), n_draws=50).read_text()
    section = _section(page)
    assert "Not run: closed_loop/calibration.parquet not found" in section
    assert "closed_loop.calibration" in section and "--study calibration" in section
    assert "<table" not in section and "Section missing" not in section
