"""The paper's claims C1-C6: estimates, intervals and verdicts on synthetic inputs with known effects."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from aquajepa.evaluation import claims, stats
from aquajepa.evaluation.report_synthetic import scenario_table, synthetic_closed_loop

DRAWS = 400
SEEDS = (11, 22, 33)
T_975_2 = 4.302652729749464  # Student t quantile, 0.975, 2 degrees of freedom


def _records(values: dict[str, tuple], replicates: int = 2, study: str = "ensemble",
             seeds: tuple[int, ...] = (-1,)) -> pd.DataFrame:
    """Validated records: ``values`` method -> (success(frame), final_error(frame)) functions of the scenario rows."""
    frames = []
    scenarios = scenario_table(replicates)
    for seed in seeds:
        for method, (success, error) in values.items():
            frame = scenarios.copy()
            frame.insert(0, "seed", seed)
            frame.insert(0, "method", method)
            frame.insert(0, "study", study)
            frame["success"] = np.asarray(success(frame), dtype=bool)
            frame["final_error"] = np.asarray(error(frame), dtype=float)
            frame["collision"] = False
            frame["min_clearance"] = 1.0
            frames.append(frame)
    return stats.validate_records(pd.concat(frames, ignore_index=True))


def _constant(success: bool, error: float):
    return (lambda f: np.full(len(f), success), lambda f: np.full(len(f), error))


def _metrics(rows: dict[tuple[str, str], tuple[float, ...]], metric: str, seeds=SEEDS) -> pd.DataFrame:
    """Prediction metrics: (method, condition) -> one value of ``metric`` per seed; other metrics 0.5."""
    out = []
    for (method, condition), values in rows.items():
        for seed, value in zip(seeds, values, strict=True):
            row = {"method": method, "seed": seed, "condition": condition, "velocity_mae": 0.5, "sonar_mae": 0.5,
                   "latent_cosine_error": 0.5, "action_rank": 0.5, "no_action_gap": 0.5}
            row[metric] = value
            out.append(row)
    return pd.DataFrame(out)


# --------------------------------------------------------------------------- statistics helpers


@pytest.mark.parametrize(("probability", "df", "expected"), [
    (0.975, 1, 12.706204736174696), (0.975, 2, T_975_2), (0.975, 10, 2.228138851986274),
    (0.995, 4, 4.604094871415897), (0.025, 3, -3.182446305284263), (0.5, 7, 0.0)])
def test_student_t_quantile_matches_tabulated_values(probability, df, expected):
    assert stats.student_t_quantile(probability, df) == pytest.approx(expected, abs=1e-6)


def test_seed_mean_interval_is_the_t_interval_and_needs_two_seeds():
    values = np.array([-0.004, -0.006, -0.005])
    mean, low, high = stats.seed_mean_interval(values)
    half = T_975_2 * values.std(ddof=1) / math.sqrt(3)
    assert (mean, low, high) == pytest.approx((-0.005, -0.005 - half, -0.005 + half), abs=1e-9)
    mean, low, high = stats.seed_mean_interval([0.3])
    assert mean == 0.3 and math.isnan(low) and math.isnan(high)
    with pytest.raises(ValueError, match="NaN"):
        stats.seed_mean_interval([0.1, float("nan")])


@pytest.mark.parametrize(("verdicts", "expected"), [
    (["reproduced", "reproduced"], "reproduced"),
    (["reproduced", "inconclusive"], "inconclusive"),
    (["reproduced", "contradicted"], "contradicted"),
    (["not estimable", "contradicted"], "contradicted"),  # a conjunction with a false part is false
    (["reproduced", "not estimable"], "not estimable"),
])
def test_compound_claims_are_conjunctions(verdicts, expected):
    assert claims.combine_verdicts(verdicts) == expected


def test_a_part_without_an_interval_must_say_why():
    with pytest.raises(ValueError, match="must say why"):
        claims.ClaimPart("q", 0.1, float("nan"), float("nan"), 0.2, "paper")


# --------------------------------------------------------------------------- C1, C5: paired closed-loop effects


@pytest.mark.parametrize(("offset", "expected"), [(-0.6, "reproduced"), (+0.6, "contradicted"), (0.0, "inconclusive")])
def test_c1_base_minus_state_only_each_verdict(offset, expected):
    # noise 0 with offset 0: identical outcomes, an interval [0, 0] that does not exclude zero.
    records = stats.validate_records(synthetic_closed_loop(
        methods=("state_only", "aquajepa_base"), replicates=3, method_offsets={"aquajepa_base": offset},
        noise=0.0 if offset == 0.0 else 0.1))
    claim = claims.claim_c1(records, n_draws=DRAWS)
    success, error = claim.parts
    assert "success" in success.quantity and "final error" in error.quantity
    base = records[records["method"] == "aquajepa_base"].sort_values("scenario_id")
    other = records[records["method"] == "state_only"].sort_values("scenario_id")
    assert error.estimate == pytest.approx(np.mean(base["final_error"].to_numpy() - other["final_error"].to_numpy()))
    assert success.estimate == pytest.approx(np.mean(base["success"].to_numpy(float) - other["success"].to_numpy(float)))
    assert error.paper == -0.189 and success.paper == 0.125
    assert error.verdict == expected and claim.verdict == expected
    assert error.low <= error.estimate <= error.high


def test_c1_not_estimable_with_one_replicate_or_without_state_only():
    one = stats.validate_records(synthetic_closed_loop(methods=("state_only", "aquajepa_base"), replicates=1))
    claim = claims.claim_c1(one, n_draws=DRAWS)
    assert claim.verdict == "not estimable"
    assert all(math.isfinite(p.estimate) and math.isnan(p.low) for p in claim.parts)
    assert "fewer than 2 episodes" in claim.parts[0].reason
    without = stats.validate_records(synthetic_closed_loop(methods=("reactive", "aquajepa_base"), replicates=2))
    assert claims.claim_c1(without, n_draws=DRAWS).parts[0].reason == "the ensemble study has no State-only episodes"
    assert claims.claim_c1(None).parts[1].reason == "the run has no ensemble closed-loop study"


def test_c5_is_the_hierarchical_seedwise_effect_against_aquajepa_s():
    records = stats.validate_records(synthetic_closed_loop(
        methods=("aquajepa_base", "aquajepa_s"), seeds=SEEDS, replicates=2, study="seedwise",
        method_offsets={"aquajepa_base": -0.5}, noise=0.1))
    claim = claims.claim_c5(records, n_draws=DRAWS, random=4)
    expected = stats.paired_effects(records, "aquajepa_base", ["aquajepa_s"], outcomes=("final_error",),
                                    n_draws=DRAWS, random=4, hierarchical=True).iloc[0]
    (part,) = claim.parts
    assert (part.estimate, part.low, part.high) == (expected["estimate"], expected["ci_low"], expected["ci_high"])
    assert part.paper == -0.118 and claim.verdict == "reproduced" and "hierarchical" in part.interval
    lacking = records[records["method"] == "aquajepa_base"]
    assert claims.claim_c5(lacking).parts[0].reason == "the seed-wise study has no AquaJEPA-S (sonar) episodes"


# --------------------------------------------------------------------------- C2, C3: prediction metrics over seeds


@pytest.mark.parametrize(("robust", "expected"), [
    ((0.003, 0.004, 0.0035), "reproduced"),    # robust lower on every seed
    ((0.012, 0.011, 0.013), "contradicted"),   # robust higher on every seed
    ((0.003, 0.012, 0.009), "inconclusive"),   # mixed signs across seeds
])
def test_c2_robust_minus_no_modality_dropout_each_verdict(robust, expected):
    ablation = (0.009, 0.008, 0.0085)
    rows = {}
    for condition in ("camera_absent", "camera_dvl_absent"):
        rows[("aquajepa_robust", condition)] = robust
        rows[("wo_modality_dropout", condition)] = ablation
    claim = claims.claim_c2(_metrics(rows, "velocity_mae"))
    differences = np.subtract(robust, ablation)
    half = T_975_2 * differences.std(ddof=1) / math.sqrt(3)
    for part in claim.parts:
        assert part.estimate == pytest.approx(differences.mean())
        assert (part.low, part.high) == pytest.approx((differences.mean() - half, differences.mean() + half))
        assert part.verdict == expected
    assert claim.parts[0].paper == pytest.approx(0.0032 - 0.0088) and claim.parts[1].paper == pytest.approx(-0.0053)
    assert claim.verdict == expected


def test_c2_needs_the_ablation_and_two_shared_seeds():
    rows = {("aquajepa_robust", "camera_absent"): (0.003, 0.004, 0.0035),
            ("aquajepa_robust", "camera_dvl_absent"): (0.003, 0.004, 0.0035)}
    claim = claims.claim_c2(_metrics(rows, "velocity_mae"))
    assert claim.verdict == "not estimable"
    assert claim.parts[0].reason == ("the prediction metrics have no w/o modality dropout rows under condition "
                                     "'camera_absent'")
    rows |= {("wo_modality_dropout", "camera_absent"): (0.009,), ("wo_modality_dropout", "camera_dvl_absent"): (0.009,)}
    one_seed = pd.concat([_metrics({k: v for k, v in rows.items() if k[0] == "aquajepa_robust"}, "velocity_mae"),
                          _metrics({k: v for k, v in rows.items() if k[0] != "aquajepa_robust"}, "velocity_mae",
                                   seeds=(11,))])
    part = claims.claim_c2(one_seed).parts[0]
    assert part.estimate == pytest.approx(0.003 - 0.009) and part.verdict == "not estimable"
    assert "one training seed (11)" in part.reason and "at least 2" in part.reason
    assert claims.claim_c2(None).parts[0].reason == "the run has no prediction metrics"


def test_c3_margin_ablation_lowers_action_rank_against_its_parent():
    rows = {("aquajepa_robust", "nominal"): (0.64, 0.62, 0.66), ("wo_margin", "nominal"): (0.55, 0.56, 0.58)}
    claim = claims.claim_c3(_metrics(rows, "action_rank"))
    (part,) = claim.parts
    assert part.estimate == pytest.approx(-0.0767, abs=1e-4) and part.paper == pytest.approx(-0.061)
    assert claim.verdict == "reproduced"
    flipped = {("aquajepa_robust", "nominal"): (0.55, 0.56, 0.58), ("wo_margin", "nominal"): (0.64, 0.62, 0.66)}
    assert claims.claim_c3(_metrics(flipped, "action_rank")).verdict == "contradicted"


# --------------------------------------------------------------------------- C4: compound


def _c4_inputs(supervised_mae: tuple, supervised_success_rate: float):
    metrics = _metrics({("supervised", "nominal"): supervised_mae, ("recurrent", "nominal"): (0.0024, 0.0025, 0.0024),
                        ("aquajepa_base", "nominal"): (0.0030, 0.0031, 0.0030)}, "velocity_mae")
    records = _records({
        "aquajepa_base": _constant(True, 0.3),
        "reactive": _constant(False, 2.0),
        # supervised succeeds on the first replicate of every cell only when its rate is 0.5
        "supervised": (lambda f: (f["replicate"] < 2 * supervised_success_rate) if supervised_success_rate < 1
                       else np.ones(len(f), bool), lambda f: np.full(len(f), 0.5))}, replicates=2)
    return metrics, records


def test_c4_both_parts_reproduced_then_the_claim_is():
    metrics, records = _c4_inputs((0.0020, 0.0021, 0.0020), 0.5)
    claim = claims.claim_c4(metrics, records, n_draws=DRAWS)
    mae, success = claim.parts
    assert "Recurrent world model" in mae.quantity  # the lowest of the others, not base
    assert mae.estimate == pytest.approx(np.mean([0.0020 - 0.0024, 0.0021 - 0.0025, 0.0020 - 0.0024]))
    assert "AquaJEPA-base" in success.quantity and success.estimate == pytest.approx(-0.5)
    assert mae.paper == pytest.approx(-0.0001) and success.paper == pytest.approx(-0.033)
    assert (mae.verdict, success.verdict, claim.verdict) == ("reproduced", "reproduced", "reproduced")


def test_c4_one_part_inconclusive_or_contradicted_decides_the_claim():
    metrics, records = _c4_inputs((0.0020, 0.0030, 0.0023), 0.5)  # MAE mixed across seeds
    claim = claims.claim_c4(metrics, records, n_draws=DRAWS)
    assert [p.verdict for p in claim.parts] == ["inconclusive", "reproduced"] and claim.verdict == "inconclusive"
    metrics, records = _c4_inputs((0.0020, 0.0021, 0.0020), 1.0)  # supervised ties base on success
    records.loc[(records["method"] == "aquajepa_base") & (records["replicate"] == 0), "success"] = False
    claim = claims.claim_c4(metrics, records, n_draws=DRAWS)
    assert claim.parts[1].estimate == pytest.approx(0.5)  # supervised is the best controller: contradicted
    assert claim.verdict == "contradicted"
    assert claims.claim_c4(None, None).parts[1].reason == "the run has no ensemble closed-loop study"


# --------------------------------------------------------------------------- C6: disturbance contrast


def _disturbance_records(success) -> pd.DataFrame:
    return _records({m: (success, lambda f: np.full(len(f), 0.5)) for m in ("aquajepa_base", "state_only")},
                    replicates=2)


def test_c6_contrast_values_by_hand():
    # Shifted halves success (replicate 1 fails), Jerlov 0.25 fails everywhere in nominal open arc only.
    def success(f):
        ok = ~((f["regime"] == "shifted") & (f["replicate"] == 1))
        return ok & ~((f["jerlov"] == 0.25) & (f["regime"] == "nominal") & (f["layout"] == "open_arc"))
    records = _disturbance_records(success)
    contrast = claims.disturbance_contrast(records, "aquajepa_base", n_draws=DRAWS)
    # shift: 12 layout/Jerlov pairs, each -0.5, except open arc 0.25 (nominal 0, shifted 0.5: +0.5)
    assert contrast.shift == pytest.approx((11 * -0.5 + 0.5) / 12)
    # visibility: 6 layout/regime pairs; only open arc nominal changes (1 -> 0)
    assert contrast.visibility == pytest.approx(-1 / 6)
    assert contrast.difference == pytest.approx(contrast.shift - contrast.visibility)
    assert contrast.jerlov == (0.10, 0.25) and contrast.estimable


@pytest.mark.parametrize(("success", "expected"), [
    (lambda f: f["regime"] == "nominal", "reproduced"),    # only the shift matters
    (lambda f: f["jerlov"] < 0.2, "contradicted"),          # only visibility matters
    (lambda f: np.ones(len(f), bool), "inconclusive"),      # nothing matters: [0, 0]
])
def test_c6_each_verdict(success, expected):
    claim = claims.claim_c6(_disturbance_records(success), n_draws=DRAWS)
    assert [p.verdict for p in claim.parts] == [expected, expected] and claim.verdict == expected
    assert claim.parts[0].paper == pytest.approx(-0.45) and claim.parts[1].paper == pytest.approx(-0.6333, abs=1e-4)


def test_c6_names_what_the_design_lacks():
    nominal_only = _disturbance_records(lambda f: f["regime"] == "nominal")
    nominal_only = nominal_only[nominal_only["regime"] == "nominal"]
    part = claims.claim_c6(nominal_only, n_draws=DRAWS).parts[0]
    assert part.verdict == "not estimable" and "both dynamics regimes" in part.reason
    one = _records({"aquajepa_base": _constant(True, 0.5), "state_only": _constant(True, 0.5)}, replicates=1)
    assert "fewer than 2 episodes" in claims.claim_c6(one, n_draws=DRAWS).parts[1].reason


def test_every_claim_is_evaluated_without_any_input():
    result = claims.evaluate_claims(None, None, None)
    assert [c.key for c in result] == ["C1", "C2", "C3", "C4", "C5", "C6"]
    assert all(c.verdict == "not estimable" and all(p.reason for p in c.parts) for c in result)
    table = claims.claims_table(result)
    assert table.data["verdict"].eq("not estimable").all() and len(table.groups) == 6
