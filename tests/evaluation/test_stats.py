"""Paired, cell-stratified statistics: hand computations, coverage, pairing errors."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from aquajepa.evaluation import stats
from aquajepa.evaluation.report_synthetic import SEEDWISE_METHODS, scenario_table, synthetic_closed_loop

BASE = stats.BASE_METHOD


def _records(methods=("aquajepa_base", "state_only"), seeds=(-1,), replicates=5, random=0, **kwargs):
    return stats.validate_records(synthetic_closed_loop(methods=methods, seeds=seeds, replicates=replicates,
                                                        random=random, **kwargs))


# --------------------------------------------------------------------------- numpy core


def test_one_draw_matches_hand_computation_on_24_cells():
    design = scenario_table(replicates=5)
    assert design["cell"].nunique() == 24
    rng = np.random.default_rng(3)
    # Shuffle the episodes so that input order differs from cell-sorted order.
    design = design.iloc[rng.permutation(len(design))].reset_index(drop=True)
    values = rng.normal(size=len(design))
    cells = design["cell"].to_numpy()

    got = stats.stratified_bootstrap(values, cells, n_draws=1, random=42)

    # By hand, following the documented consumption: one uniform per cell-sorted position.
    uniforms = np.random.default_rng(42).random((1, len(values)))[0]
    column, cell_means = 0, []
    for cell in sorted(set(cells)):
        members = np.flatnonzero(cells == cell)  # input order within the cell
        picks = [members[int(np.floor(uniforms[column + k] * members.size))] for k in range(members.size)]
        column += members.size
        cell_means.append(sum(values[p] for p in picks) / members.size)
    expected = sum(cell_means) / 24
    assert got.shape == (1,)
    assert got[0] == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_estimate_is_equal_weight_cell_mean():
    values = np.array([1.0, 3.0, 10.0])  # cell a: mean 2; cell b: 10
    cells = np.array(["a", "a", "b"])
    assert stats.stratified_mean(values, cells) == pytest.approx(6.0)
    balanced = np.arange(12.0)
    assert stats.stratified_mean(balanced, np.repeat([0, 1, 2], 4)) == pytest.approx(balanced.mean())


def test_bootstrap_is_seeded_and_shapes_follow_leading_axes():
    values = np.random.default_rng(0).normal(size=(3, 120))
    cells = np.repeat(np.arange(24), 5)
    a = stats.stratified_bootstrap(values, cells, 500, random=7)
    b = stats.stratified_bootstrap(values, cells, 500, random=7)
    c = stats.stratified_bootstrap(values, cells, 500, random=8)
    assert a.shape == (3, 500)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # Rows share the draws: identical rows give identical replicates.
    same = stats.stratified_bootstrap(np.stack([values[0], values[0]]), cells, 200, random=1)
    np.testing.assert_array_equal(same[0], same[1])


def test_one_replicate_per_cell_gives_a_degenerate_interval():
    values = np.random.default_rng(0).normal(size=24)
    replicates = stats.stratified_bootstrap(values, np.arange(24), 300, random=0)
    np.testing.assert_allclose(replicates, values.mean(), rtol=0, atol=1e-12)


def _coverage(effect_scale: float, random: int, repeats: int = 1000, n_draws: int = 1000) -> tuple[float, float]:
    """Fraction of 95% intervals covering the true mean difference, and covering zero."""
    rng = np.random.default_rng(random)
    cells = np.repeat(np.arange(24), 5)
    cell_effect = effect_scale * rng.uniform(-0.4, -0.1, 24)  # fixed strata; truth = their mean
    truth = cell_effect.mean()
    difficulty = rng.gamma(2.0, 0.3, 120)
    covers_truth = covers_zero = 0
    for _ in range(repeats):
        shared = difficulty + rng.normal(0, 0.1, 120)  # cancels in the paired difference
        base = shared + cell_effect[cells] + rng.normal(0, 0.15, 120)
        comparator = shared + rng.normal(0, 0.15, 120)
        low, high = stats.percentile_interval(stats.stratified_bootstrap(base - comparator, cells, n_draws, rng))
        covers_truth += low <= truth <= high
        covers_zero += low <= 0.0 <= high
    return covers_truth / repeats, covers_zero / repeats


# Resampling 5 replicates per cell shrinks the within-cell variance by 4/5, so the percentile
# interval's expected coverage is P(|Z| < 1.96 * sqrt(4/5)) = 0.920, not 0.95 (the paper's method is
# kept as published). 1000 repeats (not 200) make the estimate precise enough (sd 0.009) to hold it
# both inside the 0.90-0.99 band and near that expectation.
EXPECTED_COVERAGE = 0.920


def test_interval_covers_known_effect_and_zero_effect_at_nominal_rate():
    coverage_effect, zero_included = _coverage(effect_scale=1.0, random=1)
    assert 0.90 <= coverage_effect <= 0.99
    assert abs(coverage_effect - EXPECTED_COVERAGE) <= 0.03
    assert zero_included < 0.05  # a real effect of about -0.25 m is detected
    coverage_null, zero_under_null = _coverage(effect_scale=0.0, random=2)
    assert coverage_null == zero_under_null  # the truth is zero
    assert 0.90 <= zero_under_null <= 0.99
    assert abs(zero_under_null - coverage_effect) <= 0.04


def _design_units():
    """Cell codes (120,) of the benchmark's factorial design and, per scenario, the index of its
    world: scenarios that share a seed, current heading and start pose share a world."""
    from aquajepa.sim import factorial_scenarios, scenario_cell

    scenarios = factorial_scenarios(5)
    cells = np.unique([scenario_cell(s) for s in scenarios], return_inverse=True)[1]
    keys = [(s.seed, s.current_heading, s.initial_pose) for s in scenarios]
    worlds = np.unique([str(k) for k in keys], return_inverse=True)[1]
    return cells, worlds


def _design_coverage(values_of_study, truth, cells, n_studies, n_draws=400, chunk=50, random=0,
                     hierarchical=False):
    """Fraction of nominal 95 % intervals covering ``truth`` over ``n_studies`` synthetic studies.

    ``values_of_study(rng, n)`` draws n studies' paired values, (n, N) or (n, S, N); studies are
    bootstrapped ``chunk`` at a time (one chunk shares its draws, which keeps this fast)."""
    rng = np.random.default_rng(random)
    covered = 0
    for start in range(0, n_studies, chunk):
        values = values_of_study(rng, min(chunk, n_studies - start))
        boot = stats.hierarchical_bootstrap if hierarchical else stats.stratified_bootstrap
        low, high = np.moveaxis(stats.percentile_interval(boot(values, cells, n_draws, rng)), -1, 0)
        covered += int(((low <= truth) & (truth <= high)).sum())
    return covered / n_studies


def test_cell_stratified_interval_covers_on_the_benchmark_design():
    # Paired effect = fixed cell effect + a random effect of the world the episode ran in (how much
    # that map, current and start favour base) + episode noise. The bootstrap resamples the
    # replicates within each cell, which is right only if no world spans several cells: the
    # factorial design now draws every scenario's world independently.
    cells, worlds = _design_units()
    assert worlds.max() + 1 == 120  # 120 independent worlds (the old design had 15)
    cell_effect = np.random.default_rng(7).uniform(-0.4, -0.1, 24)
    truth = cell_effect.mean()

    def studies(rng, n):
        world_effect = rng.normal(0.0, 0.3, (n, worlds.max() + 1))
        return cell_effect[cells] + world_effect[:, worlds] + rng.normal(0.0, 0.1, (n, 120))

    coverage = _design_coverage(studies, truth, cells, n_studies=1000)
    # Expected 0.92, not 0.95: resampling 5 replicates shrinks the variance by 4/5 (module docstring).
    assert 0.90 <= coverage <= 0.98


def test_hierarchical_interval_covers_seeds_crossed_with_scenarios():
    # Seed-wise study: 3 training seeds run the same 120 scenarios. A scenario's effect on the paired
    # difference is shared by all seeds (crossed, not nested), so the replicates must be resampled
    # once per draw for all seed slots; per-slot resampling covered only about 0.75 here.
    cells, _ = _design_units()
    cell_effect = np.random.default_rng(8).uniform(-0.3, -0.1, 24)
    truth = cell_effect.mean()

    def studies(rng, n):
        scenario_effect = rng.normal(0.0, 0.2, (n, 1, 120))
        seed_effect = rng.normal(0.0, 0.02, (n, 3, 1))
        return cell_effect[cells] + scenario_effect + seed_effect + rng.normal(0.0, 0.1, (n, 3, 120))

    coverage = _design_coverage(studies, truth, cells, n_studies=600, hierarchical=True, random=1)
    assert 0.88 <= coverage <= 0.98


def test_intervals_need_two_episodes_per_cell():
    one = _records(replicates=1)
    effects = stats.paired_effects(one, BASE, ["state_only"], n_draws=200)
    assert effects["ci_low"].isna().all() and effects["ci_high"].isna().all()
    assert not effects["estimable"].any()
    assert effects["estimate"].notna().all()
    summary = stats.stratified_summary(one, BASE, ["state_only"], n_draws=50)
    comparator = summary[summary["method"] == "state_only"]
    assert comparator["delta_final_error_low"].isna().all() and not comparator["estimable"].any()
    means = stats.level_means(one, [BASE, "state_only"], n_draws=50)
    assert means["ci_low"].isna().all() and not means["estimable"].any()
    two = stats.paired_effects(_records(replicates=2), BASE, ["state_only"], n_draws=200)
    assert two["estimable"].all() and (two["ci_low"] < two["ci_high"]).all()
    assert stats.interval_estimable(["a", "a", "b", "b"]) and not stats.interval_estimable(["a", "a", "b"])


def test_hierarchical_with_one_seed_is_bitwise_the_stratified_bootstrap():
    values = np.random.default_rng(5).normal(size=(2, 120))
    cells = np.repeat(np.arange(24), 5)
    stratified = stats.stratified_bootstrap(values, cells, 1000, random=11)
    hierarchical = stats.hierarchical_bootstrap(values[:, None, :], cells, 1000, random=11)
    np.testing.assert_array_equal(stratified, hierarchical)


def test_hierarchical_resamples_whole_seeds():
    # No within-seed variation: every draw is the mean of 3 seed means drawn with replacement.
    values = np.repeat(np.array([[0.0], [1.0], [2.0]]), 48, axis=1)
    replicates = stats.hierarchical_bootstrap(values, np.repeat(np.arange(24), 2), 4000, random=0)
    np.testing.assert_allclose(np.round(replicates * 3), replicates * 3, atol=1e-9)
    assert replicates.min() == pytest.approx(0.0) and replicates.max() == pytest.approx(2.0)
    assert replicates.mean() == pytest.approx(1.0, abs=0.03)


def test_win_tie_loss_counts_exact_ties_only():
    diffs = np.array([-1e-12, 0.0, -0.0, 1e-12, -0.3, 0.0])
    assert stats.win_tie_loss(diffs) == (2, 3, 1)
    assert stats.win_tie_loss(diffs, lower_is_better=False) == (1, 3, 2)


def test_percentile_interval_rejects_bad_level():
    with pytest.raises(ValueError, match="level"):
        stats.percentile_interval(np.zeros(10), level=1.5)


def test_core_rejects_bad_inputs():
    with pytest.raises(ValueError, match="episode axis"):
        stats.stratified_bootstrap(np.zeros(5), np.arange(4), 10)
    with pytest.raises(ValueError, match="NaN"):
        stats.stratified_bootstrap(np.array([0.0, np.nan]), np.arange(2), 10)
    with pytest.raises(ValueError, match="n_draws"):
        stats.stratified_bootstrap(np.zeros(4), np.arange(4), 0)


# --------------------------------------------------------------------------- record level


def test_paired_effects_match_direct_computation_and_count_ties():
    records = _records(method_offsets={BASE: -0.2})
    comparator = records["method"] == "state_only"
    # Make five episodes exact ties.
    tied = records.loc[comparator, "scenario_id"].iloc[:5].tolist()
    for scenario in tied:
        base_value = records.loc[(records["method"] == BASE) & (records["scenario_id"] == scenario), "final_error"]
        records.loc[comparator & (records["scenario_id"] == scenario), "final_error"] = base_value.iloc[0]
    effects = stats.paired_effects(records, BASE, ["state_only"], n_draws=2000, random=0)
    fe = effects.set_index("outcome").loc["final_error"]
    base = records[records["method"] == BASE].set_index("scenario_id")["final_error"]
    other = records[comparator].set_index("scenario_id")["final_error"]
    diff = (base - other.loc[base.index]).to_numpy()
    assert fe["estimate"] == pytest.approx(diff.mean())
    assert (fe["wins"], fe["ties"], fe["losses"]) == ((diff < 0).sum(), 5, (diff > 0).sum())
    assert fe["ci_low"] < fe["estimate"] < fe["ci_high"] < 0
    assert fe["bootstrap"] == "stratified" and fe["n_episodes"] == 120


def test_success_difference_uses_paired_indicators():
    records = _records(replicates=2)
    base = records["method"] == BASE
    cells = records.loc[base, "cell"].to_numpy()
    # Same success pattern for both methods -> every paired difference is 0: a zero-width interval,
    # although success varies across episodes (an unpaired bootstrap would give a wide interval).
    pattern = np.resize([True, False, False], base.sum())
    records.loc[base, "success"] = pattern
    records.loc[~base, "success"] = pattern
    su = stats.paired_effects(records, BASE, ["state_only"], n_draws=500).set_index("outcome").loc["success"]
    assert (su["estimate"], su["ci_low"], su["ci_high"]) == (0.0, 0.0, 0.0)
    assert su["ties"] == base.sum()
    # Base succeeds exactly where the comparator fails in cell 0 only: Δ = +1 in that cell's episodes.
    first_cell = cells == sorted(set(cells))[0]
    flipped = pattern.copy()
    flipped[first_cell] = ~pattern[first_cell]
    records.loc[base, "success"] = np.where(first_cell, True, pattern)
    records.loc[~base, "success"] = np.where(first_cell, False, pattern)
    su = stats.paired_effects(records, BASE, ["state_only"], n_draws=500).set_index("outcome").loc["success"]
    assert su["estimate"] == pytest.approx(1.0 / 24)
    assert (su["wins"], su["ties"], su["losses"]) == (first_cell.sum(), base.sum() - first_cell.sum(), 0)


def test_missing_episode_is_an_error_naming_method_and_scenario():
    records = _records()
    drop = (records["method"] == "state_only") & (records["scenario_id"] == "east_corridor/j0.15/shifted/r3")
    with pytest.raises(ValueError, match=r"'state_only' lacks.*east_corridor/j0\.15/shifted/r3"):
        stats.paired_effects(records[~drop], BASE, ["state_only"], n_draws=10)
    extra = records[records["method"] == "state_only"].iloc[:1].assign(scenario_id="open_arc/j0.10/nominal/r9")
    with pytest.raises(ValueError, match=r"'aquajepa_base' lacks.*open_arc/j0\.10/nominal/r9"):
        stats.paired_outcomes(pd.concat([records, extra]), BASE, ["state_only"], "final_error")


def test_missing_seed_pairing_is_an_error():
    records = _records(methods=("aquajepa_base", "aquajepa_s"), seeds=(11, 22))
    drop = (records["method"] == "aquajepa_s") & (records["seed"] == 22)
    with pytest.raises(ValueError, match=r"'aquajepa_s' lacks.*seed 22"):
        stats.paired_effects(records[~drop], BASE, ["aquajepa_s"], n_draws=10)
    drop = (records["seed"] == 22) & (records["scenario_id"] == "open_arc/j0.25/nominal/r1")
    with pytest.raises(ValueError, match=r"seed 22.*open_arc/j0\.25/nominal/r1"):
        stats.paired_effects(records[~drop], BASE, ["aquajepa_s"], n_draws=10)


def test_validate_records_names_problems():
    records = synthetic_closed_loop(methods=(BASE,), replicates=1)
    with pytest.raises(ValueError, match=r"ensemble\.parquet: missing column\(s\) \['cell'\]"):
        stats.validate_records(records.drop(columns="cell"), "ensemble.parquet")
    with pytest.raises(ValueError, match="duplicate"):
        stats.validate_records(pd.concat([records, records.iloc[:1]]))
    with pytest.raises(ValueError, match="non-finite final_error"):
        stats.validate_records(records.assign(final_error=np.inf))
    with pytest.raises(ValueError, match=r"missing values in column\(s\) \['success'\]"):
        stats.validate_records(records.assign(success=None))
    with pytest.raises(ValueError, match="mix several"):
        stats.validate_records(records.assign(cell="one_cell"))


def test_seedwise_effects_are_hierarchical_and_reduce_with_one_seed():
    three = _records(methods=SEEDWISE_METHODS[:3], seeds=(11, 22, 33), method_offsets={"aquajepa_s": 0.15})
    effects = stats.paired_effects(three, BASE, ["aquajepa_c", "aquajepa_s"], n_draws=2000).set_index(
        ["comparator", "outcome"])
    s = effects.loc[("aquajepa_s", "final_error")]
    assert s["bootstrap"] == "hierarchical" and s["n_episodes"] == 360 and s["n_seeds"] == 3
    assert s["ci_high"] < 0
    per_seed = stats.per_seed_estimates(three, BASE, ["aquajepa_s"])
    assert list(per_seed.columns) == [11, 22, 33]
    assert per_seed.loc["aquajepa_s"].mean() == pytest.approx(s["estimate"])

    one = three[three["seed"] == 11]
    hierarchical = stats.paired_effects(one, BASE, ["aquajepa_s"], n_draws=1000, hierarchical=True)
    stratified = stats.paired_effects(one, BASE, ["aquajepa_s"], n_draws=1000, hierarchical=False)
    columns = ["estimate", "ci_low", "ci_high", "wins", "ties", "losses"]
    pd.testing.assert_frame_equal(hierarchical[columns], stratified[columns])


def test_stratified_summary_levels_match_direct_counts():
    records = _records(methods=(BASE, "state_only", "reactive"), method_offsets={"reactive": 0.5})
    summary = stats.stratified_summary(records, BASE, ["state_only", "reactive"], n_draws=300)
    assert list(summary.drop_duplicates("factor")["factor"]) == ["layout", "jerlov", "regime"]
    assert list(summary[summary["factor"] == "layout"]["level"].drop_duplicates()) == list(stats.LAYOUT_ORDER)
    row = summary[(summary["factor"] == "jerlov") & (summary["level"] == 0.15)
                  & (summary["method"] == "reactive")].iloc[0]
    at = records[records["jerlov"] == 0.15]
    assert row["successes"] == at.loc[at["method"] == "reactive", "success"].sum()
    assert row["n_episodes"] == 30
    diff = (at[at["method"] == BASE].set_index("scenario_id")["final_error"]
            - at[at["method"] == "reactive"].set_index("scenario_id")["final_error"])
    assert row["delta_final_error"] == pytest.approx(diff.mean())
    assert row["delta_final_error_low"] < row["delta_final_error"] < row["delta_final_error_high"]
    base_row = summary[(summary["method"] == BASE)].iloc[0]
    assert np.isnan(base_row["delta_final_error"])


def test_level_means_with_paired_cell_intervals():
    records = _records(methods=(BASE, "state_only"))
    means = stats.level_means(records, [BASE, "state_only"], "jerlov", n_draws=500)
    assert len(means) == 8
    direct = records.groupby(["method", "jerlov"])["final_error"].mean()
    for _, row in means.iterrows():
        assert row["mean"] == pytest.approx(direct[(row["method"], row["level"])])
        assert row["ci_low"] <= row["mean"] <= row["ci_high"]


def test_closed_loop_summary_counts():
    records = _records(methods=(BASE,), replicates=1)
    summary = stats.closed_loop_summary(records).iloc[0]
    assert summary["n_episodes"] == 24
    assert summary["successes"] == records["success"].sum()
    assert summary["final_error_mean"] == pytest.approx(records["final_error"].mean())


@pytest.mark.parametrize(("estimate", "low", "high", "paper", "expected"), [
    (-0.19, -0.24, -0.14, -0.189, "reproduced"),       # same sign, interval excludes zero
    (+0.12, +0.05, +0.20, -0.189, "contradicted"),     # opposite sign, interval excludes zero
    (-0.02, -0.06, +0.03, -0.189, "inconclusive"),     # interval includes zero
    (-0.02, -0.06, 0.0, -0.189, "inconclusive"),       # touching zero is not excluding it
    (+0.03, +0.01, +0.05, 0.0, "inconclusive"),        # the paper claims no direction
    (+1.05, float("nan"), float("nan"), +0.5, "not estimable"),  # fewer than two episodes per cell
])
def test_claim_verdict_rule(estimate, low, high, paper, expected):
    from aquajepa.evaluation.stats import CLAIM_VERDICTS, claim_verdict

    assert claim_verdict(estimate, low, high, paper) == expected
    assert expected in CLAIM_VERDICTS
