"""The pre-registered calibration criteria on synthetic records: each can pass and fail, and a
controller or regime that was not run is "not run", not a verdict."""

from __future__ import annotations

import math

import pandas as pd
import pytest

from aquajepa.benchmark.calibration import (
    FAIL,
    NOT_RUN,
    PASS,
    evaluate_criteria,
    summarize,
)


def _episodes(method: str, regime: str, successes: int, episodes: int, collisions: int = 0,
              layout: str = "open_arc") -> list[dict]:
    """``episodes`` records of one controller and regime: the first ``successes`` succeed, the last
    ``collisions`` hit an obstacle (failures)."""
    return [{"method": method, "regime": regime, "layout": layout, "jerlov": 0.1, "success": i < successes,
             "final_error": 0.5 if i < successes else 3.0, "collision": i >= episodes - collisions,
             "seabed_contact": False} for i in range(episodes)]


def _calibrated() -> list[dict]:
    """Every criterion met: blind 30 %, reactive 50 % with shifted 0.25 vs nominal 0.75, oracle
    100 % nominal and 80 % shifted, collided episodes all failures."""
    return (_episodes("blind", "nominal", 5, 10, collisions=4) + _episodes("blind", "shifted", 1, 10)
            + _episodes("reactive", "nominal", 15, 20) + _episodes("reactive", "shifted", 5, 20, collisions=2)
            + _episodes("oracle", "nominal", 20, 20) + _episodes("oracle", "shifted", 16, 20))


def _verdicts(records) -> dict[str, str]:
    return {c.id: c.verdict for c in evaluate_criteria(records)}


def test_every_criterion_passes_on_a_calibrated_benchmark():
    checks = {c.id: c for c in evaluate_criteria(_calibrated())}
    assert list(checks) == ["C-blind", "C-react-all", "C-react-shift", "C-oracle-nom", "C-oracle-shift",
                            "C-collision"]
    assert {c.verdict for c in checks.values()} == {PASS}
    assert checks["C-blind"].value == pytest.approx(0.30) and checks["C-blind"].measured == "30.0% (6/20)"
    assert checks["C-react-all"].value == pytest.approx(0.50)
    assert checks["C-react-shift"].value == pytest.approx(0.25)
    assert checks["C-react-shift"].measured == "25.0% (5/20) vs 0.6 x 75.0% (15/20)"
    assert checks["C-oracle-nom"].value == 1.0 and checks["C-oracle-shift"].value == pytest.approx(0.8)
    assert checks["C-collision"].value == pytest.approx(6 / 100)
    assert "0 of 6 collided episodes" in checks["C-collision"].measured
    assert "blind 20%" in checks["C-collision"].measured and "oracle 0%" in checks["C-collision"].measured
    # A DataFrame of the same rows (the study table) gives the same verdicts.
    assert _verdicts(pd.DataFrame(_calibrated())) == _verdicts(_calibrated())


def _replace(records: list[dict], method: str, regime: str, successes: int, episodes: int) -> list[dict]:
    """``records`` with one controller's regime replaced by ``successes`` of ``episodes``."""
    kept = [r for r in records if not (r["method"] == method and r["regime"] == regime)]
    return kept + _episodes(method, regime, successes, episodes)


@pytest.mark.parametrize(("criterion", "method", "regime", "successes"), [
    ("C-blind", "blind", "shifted", 3),  # blind 8/20 = 40 % > 35 %
    ("C-blind", "blind", "nominal", 7),  # 8/20 again, from the other regime
    ("C-oracle-nom", "oracle", "nominal", 18),  # 90 % < 95 %
    ("C-oracle-shift", "oracle", "shifted", 13),  # 65 % < 70 %
])
def test_each_threshold_criterion_can_fail(criterion, method, regime, successes):
    verdicts = _verdicts(_replace(_calibrated(), method, regime, successes, 20 if method == "oracle" else 10))
    assert verdicts[criterion] == FAIL
    assert all(v == PASS for c, v in verdicts.items() if c != criterion), verdicts


def test_the_reactive_criteria_can_fail_apart():
    # 26/40 = 65 % > 60 %, while the shift still costs it enough (6/20 <= 0.6 x 20/20)
    too_good = _replace(_calibrated(), "reactive", "nominal", 20, 20)
    too_good = _replace(too_good, "reactive", "shifted", 6, 20)
    verdicts = _verdicts(too_good)
    assert verdicts["C-react-all"] == FAIL and verdicts["C-react-shift"] == PASS


def test_the_shift_criterion_fails_when_the_shift_costs_the_reactive_law_too_little():
    # reactive 16/40 = 40 % overall (passes C-react-all), but shifted 50 % > 0.6 x nominal 30 %
    records = [r for r in _calibrated() if r["method"] != "reactive"]
    records += _episodes("reactive", "nominal", 6, 20) + _episodes("reactive", "shifted", 10, 20)
    verdicts = _verdicts(records)
    assert verdicts["C-react-all"] == PASS and verdicts["C-react-shift"] == FAIL


def test_a_success_despite_an_obstacle_collision_fails_the_collision_rule():
    records = _calibrated()
    next(r for r in records if r["method"] == "oracle" and r["success"])["collision"] = True
    check = next(c for c in evaluate_criteria(records) if c.id == "C-collision")
    assert check.verdict == FAIL and "1 of 7 collided episodes counted as a success" in check.measured


def test_controllers_or_regimes_not_run_are_not_judged():
    blind_only = _episodes("blind", "nominal", 2, 10)
    verdicts = _verdicts(blind_only)
    assert verdicts == {"C-blind": PASS, "C-react-all": NOT_RUN, "C-react-shift": NOT_RUN,
                        "C-oracle-nom": NOT_RUN, "C-oracle-shift": NOT_RUN, "C-collision": PASS}
    # A reactive run on the nominal regime alone cannot be judged on the shift.
    assert _verdicts(_episodes("reactive", "nominal", 2, 10))["C-react-shift"] == NOT_RUN
    # Learned methods' rows are ignored (the calibration never looks at them).
    learned = _episodes("aquajepa_base", "nominal", 10, 10)
    assert set(_verdicts(learned).values()) == {NOT_RUN}
    assert all(c.value is None and c.measured == "-" for c in evaluate_criteria(learned))


def test_summary_by_controller_regime_and_layout():
    records = _calibrated() + _episodes("oracle", "nominal", 0, 4, collisions=4, layout="north_slalom")
    for row in records[:3]:
        row["seabed_contact"] = True
    summary = summarize(records)
    assert list(summary) == ["blind", "reactive", "oracle"]
    blind = summary["blind"]
    assert (blind["all"]["successes"], blind["all"]["episodes"]) == (6, 20)
    assert blind["all"]["collision"] == pytest.approx(0.2) and blind["all"]["seabed"] == pytest.approx(0.15)
    assert blind["all"]["final_error"] == pytest.approx((6 * 0.5 + 14 * 3.0) / 20)
    assert blind["regime=shifted"]["success"] == pytest.approx(0.1)
    oracle = summary["oracle"]
    assert (oracle["layout=north_slalom"]["successes"], oracle["layout=north_slalom"]["episodes"]) == (0, 4)
    assert oracle["layout=north_slalom"]["collision"] == 1.0
    assert (oracle["layout=open_arc"]["successes"], oracle["layout=open_arc"]["episodes"]) == (36, 40)
    assert "cpu_s_per_episode" not in oracle
    # A record without seabed_contact (older tables) gives NaN, not an error.
    bare = [{k: v for k, v in r.items() if k != "seabed_contact"} for r in _episodes("blind", "nominal", 1, 2)]
    assert math.isnan(summarize(bare)["blind"]["all"]["seabed"])
