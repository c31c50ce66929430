"""Paired, cell-stratified statistics for the closed-loop benchmark (SPEC section 8).

The inferential unit is a whole paired episode: AquaJEPA-base and a comparator ran the same
scenario (pose, current, lighting, map, dynamics), so their per-episode outcomes are differenced
(base minus comparator) and only those differences are resampled; frames and control steps are
never resampled.

The design's independent units (``sim.factorial_scenarios``): every scenario is its own world,
seeded from its whole id, so the 24 cells share nothing and the replicates of a cell are
independent draws: the cell-stratified bootstrap resamples them within each cell. In the
seed-wise study the training seeds are crossed with the scenarios (every seed runs the same
120), so a scenario's world weighs on every seed's outcome alike: the hierarchical bootstrap
resamples seeds and, once per draw for all seed slots together, the replicates within each cell
(a two-way "pigeonhole" bootstrap). Resampling replicates independently for each slot, as if
scenarios were nested in seeds, would average the scenario variance over the slots and make
the interval too narrow (coverage 0.75 instead of 0.93 in the crossed simulation of
``tests/evaluation/test_stats.py``).

An interval needs at least two episodes in every cell (``MIN_EPISODES_PER_CELL``): with one,
the within-cell resampling has nothing to vary and the percentile interval collapses to the
point estimate. Such intervals are returned as NaN with ``estimable`` False, and printed as
not estimable (``n/e``), never as a zero-width ``[x, x]``.

Two layers:

* numpy core (pure, seeded, vectorized): :func:`cell_weights`, :func:`stratified_mean`,
  :func:`stratified_bootstrap`, :func:`hierarchical_bootstrap`, :func:`percentile_interval`,
  :func:`win_tie_loss`;
* record level (pandas in, pandas out): :func:`paired_outcomes` aligns per-episode records
  (schema in ``docs/interfaces.md``) into arrays and refuses missing pairings with a
  ``ValueError`` naming the method, seed and scenario ids; :func:`paired_effects`,
  :func:`stratified_summary`, :func:`closed_loop_summary` and :func:`level_means` build the
  summaries that tables and figures print.

Random-number consumption (documented because tests rely on it). For ``n_draws`` draws over
``N`` episodes, :func:`stratified_bootstrap` makes exactly one call ``rng.random((n_draws, N))``.
Column ``j`` of that array belongs to the ``j``-th episode position in cell-sorted order (cells
sorted by label, episodes within a cell in input order); its uniform ``u`` picks replicate
``floor(u * n_c)`` of that cell, where ``n_c`` is the cell's size. :func:`hierarchical_bootstrap`
over ``S`` seeds first calls ``rng.random((n_draws, N))`` (the replicates of a draw, exactly as
above, shared by all its seed slots) and only then ``rng.integers(0, S, (n_draws, S))`` to
choose which training seed fills each slot. With one seed the seed choice is always 0 and the
replicate uniforms are the same numbers the stratified bootstrap draws, so the two give
bitwise-identical replicates for the same generator seed.

The statistic of a draw is the equal-weight mean over cells of the within-cell mean (for the
hierarchical bootstrap: averaged over the ``S`` seed slots). For a balanced design this equals
the plain mean over episodes. Note the usual small-sample property of the percentile bootstrap:
resampling ``n_c`` replicates shrinks the within-cell variance by ``(n_c - 1) / n_c``, so with
5 replicates per cell the 95 % interval covers slightly below its nominal rate (0.91-0.92 in
simulation, in line with P(|Z| < 1.96 sqrt(4/5)) = 0.92); the paper's method is kept as published.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from aquajepa.facts import EVALUATION_LAYOUTS, REGIMES

BASE_METHOD = "aquajepa_base"
FACTORS = ("layout", "jerlov", "regime")
LAYOUT_ORDER = EVALUATION_LAYOUTS
REGIME_ORDER = REGIMES
REQUIRED_RECORD_COLUMNS = (
    "method", "seed", "scenario_id", "layout", "jerlov", "regime", "cell",
    "success", "final_error", "collision", "min_clearance",
)
OPTIONAL_RECORD_COLUMNS = ("study", "replicate", "mean_error", "command_tv", "wall_time")
OUTCOMES = ("final_error", "success")
MIN_EPISODES_PER_CELL = 2  # fewer in any cell: the within-cell resampling cannot vary (not estimable)

RandomSource = int | np.random.Generator


# --------------------------------------------------------------------------- numpy core


@dataclass(frozen=True)
class CellLayout:
    """How episodes group into cells.

    ``labels`` (C,) sorted unique cell labels; ``order`` (N,) episode indices in cell-sorted
    order; ``sizes`` (C,) episodes per cell; ``position_cell`` (N,) cell index of each sorted
    position; ``position_start`` / ``position_size`` (N,) start and size of that position's cell.
    """

    labels: np.ndarray
    order: np.ndarray
    sizes: np.ndarray
    position_cell: np.ndarray
    position_start: np.ndarray
    position_size: np.ndarray

    @property
    def n_cells(self) -> int:
        return int(self.sizes.size)

    def position_weights(self) -> np.ndarray:
        """(N,) weight of each sorted position: ``1 / (C * n_c)``, so a dot product with
        cell-sorted values gives the equal-weight mean of cell means."""
        return 1.0 / (self.n_cells * self.position_size.astype(np.float64))


def cell_layout(cells: Sequence | np.ndarray) -> CellLayout:
    """Group episodes by cell label. ``cells`` (N,) labels (any sortable type); N >= 1."""
    cells = np.asarray(cells)
    if cells.ndim != 1 or cells.size == 0:
        raise ValueError(f"cells must be a non-empty 1-D array of labels, got shape {cells.shape}")
    labels, codes = np.unique(cells, return_inverse=True)
    order = np.argsort(codes, kind="stable")
    sizes = np.bincount(codes, minlength=labels.size)
    starts = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    position_cell = codes[order]
    return CellLayout(labels=labels, order=order, sizes=sizes, position_cell=position_cell,
                      position_start=starts[position_cell], position_size=sizes[position_cell])


def cell_weights(cells: Sequence | np.ndarray) -> np.ndarray:
    """(N,) per-episode weights ``1 / (C * n_c)`` (in input order) of the equal-weight cell mean."""
    layout = cell_layout(cells)
    weights = np.empty(layout.order.size)
    weights[layout.order] = layout.position_weights()
    return weights


def _check_values(values: np.ndarray, n_episodes: int, name: str = "values") -> np.ndarray:
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 0 or values.shape[-1] != n_episodes:
        raise ValueError(f"{name} must have the episode axis last with {n_episodes} entries, "
                         f"got shape {values.shape}")
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name} contains NaN or infinite entries")
    return values


def stratified_mean(values: np.ndarray, cells: Sequence | np.ndarray) -> np.ndarray:
    """Equal-weight mean over cells of within-cell means.

    ``values`` (..., N) per-episode values (e.g. paired differences in m); ``cells`` (N,).
    Returns shape (...). Equals ``values.mean(-1)`` for a balanced design.
    """
    weights = cell_weights(cells)
    return _check_values(values, weights.size) @ weights


def _rng(random: RandomSource) -> np.random.Generator:
    return random if isinstance(random, np.random.Generator) else np.random.default_rng(random)


def _replicate_positions(uniforms: np.ndarray, layout: CellLayout) -> np.ndarray:
    """Map uniforms (..., N) in [0, 1) to resampled episode indices (..., N) in input order."""
    local = (uniforms * layout.position_size).astype(np.int64)
    # Guard the float edge case u * n rounding up to n.
    np.minimum(local, layout.position_size - 1, out=local)
    return layout.order[layout.position_start + local]


def interval_estimable(cells: Sequence | np.ndarray) -> bool:
    """Whether a cell-stratified interval means anything: every cell holds at least
    ``MIN_EPISODES_PER_CELL`` episodes (one episode leaves nothing to resample)."""
    return bool(cell_layout(cells).sizes.min() >= MIN_EPISODES_PER_CELL)


def _check_draws(n_draws: int) -> None:
    if int(n_draws) != n_draws or n_draws < 1:
        raise ValueError(f"n_draws must be a positive integer, got {n_draws!r}")


def stratified_bootstrap(values: np.ndarray, cells: Sequence | np.ndarray, n_draws: int = 10_000,
                         random: RandomSource = 0) -> np.ndarray:
    """Cell-stratified paired bootstrap replicates of :func:`stratified_mean`.

    Each draw resamples, within every cell, ``n_c`` whole episodes with replacement, averages
    within the cell, then averages the cell means with equal weight. ``values`` (..., N): one or
    several outcome rows over the same N episodes (all rows share the draws, i.e. common random
    numbers); ``cells`` (N,) labels; ``random`` an int seed or a numpy Generator. Returns
    (..., n_draws). RNG use: one ``rng.random((n_draws, N))`` (module docstring).
    """
    layout = cell_layout(cells)
    values = _check_values(values, layout.order.size)
    _check_draws(n_draws)
    uniforms = _rng(random).random((n_draws, layout.order.size))
    # One seed slot that always holds the only seed: the same code path as the hierarchical
    # bootstrap, so that the two agree bitwise when S = 1.
    return _resampled_statistic(values[..., None, :], layout, uniforms[:, None, :],
                                np.zeros((n_draws, 1), dtype=np.int64))


def _resampled_statistic(values: np.ndarray, layout: CellLayout, uniforms: np.ndarray,
                         seed_slots: np.ndarray) -> np.ndarray:
    """values (..., S, N); uniforms (D, S or 1, N); seed_slots (D, S) -> (..., D) draw statistics."""
    n_episodes = values.shape[-1]
    # Flat positions into a row-major (S, N) block: one cheap 1-D gather per outcome row.
    positions = seed_slots[:, :, None] * n_episodes + _replicate_positions(uniforms, layout)
    weights = layout.position_weights()
    flat = values.reshape((-1, values.shape[-2] * n_episodes))
    # Loop over outcome rows, not draws: keeps memory at one (D, S, N) gather at a time.
    out = np.stack([(block[positions] @ weights).mean(-1) for block in flat])
    return out.reshape(values.shape[:-2] + (uniforms.shape[0],))


def hierarchical_bootstrap(values: np.ndarray, cells: Sequence | np.ndarray, n_draws: int = 10_000,
                           random: RandomSource = 0) -> np.ndarray:
    """Seed-wise hierarchical paired bootstrap.

    ``values`` (..., S, N): paired values for S training seeds over the same N scenarios (the same
    cell labels ``cells`` (N,) for every seed: seeds and scenarios are crossed). Each draw
    resamples the replicates within each cell as in :func:`stratified_bootstrap`, once for all
    seed slots (a scenario is one unit whichever seed ran it), and S seeds with replacement; the
    statistic is the mean over slots of the equal-weight cell mean. Returns (..., n_draws). With
    S = 1 the result equals :func:`stratified_bootstrap` bitwise for the same ``random`` (module
    docstring).
    """
    layout = cell_layout(cells)
    values = _check_values(values, layout.order.size)
    if values.ndim < 2:
        raise ValueError(f"values must have shape (..., S, N), got {values.shape}")
    _check_draws(n_draws)
    n_seeds = values.shape[-2]
    rng = _rng(random)
    # (D, 1, N): one replicate draw per bootstrap draw, broadcast over the seed slots.
    uniforms = rng.random((n_draws, 1, layout.order.size))
    seed_slots = rng.integers(0, n_seeds, size=(n_draws, n_seeds))
    return _resampled_statistic(values, layout, uniforms, seed_slots)


def percentile_interval(replicates: np.ndarray, level: float = 0.95) -> np.ndarray:
    """Percentile interval of bootstrap replicates (..., n_draws) -> (..., 2) [low, high]."""
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must be in (0, 1), got {level}")
    tail = 100.0 * (1.0 - level) / 2.0
    return np.moveaxis(np.percentile(replicates, [tail, 100.0 - tail], axis=-1), 0, -1)


def student_t_quantile(probability: float, df: float) -> float:
    """Quantile of Student's t distribution with ``df >= 1`` degrees of freedom (numpy only).

    With ``t = sqrt(df) tan(theta)`` the angle ``theta`` has density proportional to
    ``cos(theta) ** (df - 1)`` on (-pi/2, pi/2), bounded and smooth for df >= 1, so the CDF is a
    finite integral: trapezoid rule on 2**16 steps, inverted by interpolation (exact for df = 1,
    within 1e-7 of the tabulated quantiles otherwise).
    """
    if not 0.0 < probability < 1.0:
        raise ValueError(f"probability must be in (0, 1), got {probability}")
    if not df >= 1.0:
        raise ValueError(f"df must be >= 1, got {df}")
    if probability < 0.5:
        return -student_t_quantile(1.0 - probability, df)
    theta = np.linspace(0.0, np.pi / 2.0, 2**16 + 1)
    density = np.cos(theta) ** (df - 1.0)
    cumulative = np.concatenate(([0.0], np.cumsum((density[1:] + density[:-1]) / 2.0)))
    # P(0 < T < t) = (probability - 1/2), i.e. a fraction 2 * probability - 1 of the half-mass.
    angle = float(np.interp(2.0 * probability - 1.0, cumulative / cumulative[-1], theta))
    return float(np.sqrt(df) * np.tan(angle))


def seed_mean_interval(values: Sequence[float] | np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """Mean of per-seed values (e.g. one paired difference per training seed) with its Student-t
    interval, ``mean +- t_{(1+level)/2, S-1} * sd / sqrt(S)`` (sd with ddof 1).

    The unit is the training seed: with three seeds a percentile bootstrap has only ten distinct
    resamples and understates the spread, the t interval does not. Returns (mean, low, high); the
    bounds are NaN with fewer than two seeds (no spread to estimate), the mean is NaN with none.
    Raises ``ValueError`` for non-finite values.
    """
    values = np.asarray(values, dtype=np.float64).ravel()
    if not np.all(np.isfinite(values)):
        raise ValueError("per-seed values contain NaN or infinite entries")
    if values.size == 0:
        return float("nan"), float("nan"), float("nan")
    mean = float(values.mean())
    if values.size < 2:
        return mean, float("nan"), float("nan")
    half = student_t_quantile(0.5 + level / 2.0, values.size - 1) * float(values.std(ddof=1)) / np.sqrt(values.size)
    return mean, mean - half, mean + half


CLAIM_VERDICTS = ("reproduced", "contradicted", "inconclusive", "not estimable")


def claim_verdict(estimate: float, low: float, high: float, paper_value: float) -> str:
    """The verdict on one of the paper's claims from our estimate and its interval (docs/evaluation.md).

    ``reproduced``: our estimate has the paper's sign and the interval [low, high] excludes zero;
    ``contradicted``: the opposite sign and the interval excludes zero; ``inconclusive``: the
    interval includes zero (or the paper's value is zero); ``not estimable``: no interval (NaN
    bounds, fewer than two episodes per cell). Computed, never typed.
    """
    if not all(np.isfinite(v) for v in (estimate, low, high)):
        return "not estimable"
    if low <= 0.0 <= high or paper_value == 0.0:
        return "inconclusive"
    return "reproduced" if np.sign(estimate) == np.sign(paper_value) else "contradicted"


def win_tie_loss(differences: np.ndarray, lower_is_better: bool = True) -> tuple[int, int, int]:
    """Counts of base wins, exact ties and losses from paired differences (base minus comparator).

    For final error (``lower_is_better``) a win is a negative difference; ties are exact zeros
    (no tolerance: equal floats from identical runs are ties, anything else is not).
    """
    differences = np.asarray(differences, dtype=np.float64)
    if np.isnan(differences).any():
        raise ValueError("differences contain NaN")
    better = differences < 0 if lower_is_better else differences > 0
    worse = differences > 0 if lower_is_better else differences < 0
    return int(better.sum()), int((differences == 0).sum()), int(worse.sum())


# --------------------------------------------------------------------------- record level


def validate_records(records: pd.DataFrame, source: str = "records") -> pd.DataFrame:
    """Check the per-episode closed-loop schema; returns a copy with normalized dtypes.

    Raises ``ValueError`` naming ``source`` and the missing columns, duplicate
    (method, seed, scenario_id) rows or non-finite final errors.
    """
    missing = [c for c in REQUIRED_RECORD_COLUMNS if c not in records.columns]
    if missing:
        raise ValueError(f"{source}: missing column(s) {missing}; expected the per-episode record "
                         f"schema of docs/interfaces.md")
    if records.empty:
        raise ValueError(f"{source}: no rows")
    nulls = [c for c in REQUIRED_RECORD_COLUMNS if records[c].isna().any()]
    if nulls:
        raise ValueError(f"{source}: missing values in column(s) {nulls}")
    out = records.copy()
    out["seed"] = out["seed"].astype(np.int64)
    out["jerlov"] = out["jerlov"].astype(np.float64)
    for column in ("success", "collision"):
        out[column] = out[column].astype(bool)
    for column in ("method", "scenario_id", "layout", "regime", "cell"):
        out[column] = out[column].astype(str)
    factors_per_cell = out.groupby("cell")[list(FACTORS)].nunique()
    mixed = factors_per_cell[(factors_per_cell > 1).any(axis=1)]
    if not mixed.empty:
        raise ValueError(f"{source}: cell(s) {mixed.index[:5].tolist()} mix several (layout, jerlov, regime) "
                         f"combinations; a cell must be one factor combination")
    duplicated = out.duplicated(["method", "seed", "scenario_id"], keep=False)
    if duplicated.any():
        rows = out.loc[duplicated, ["method", "seed", "scenario_id"]].drop_duplicates().head(5)
        raise ValueError(f"{source}: duplicate (method, seed, scenario_id) rows, e.g. "
                         f"{rows.to_dict('records')}")
    bad = ~np.isfinite(out["final_error"].astype(np.float64))
    if bad.any():
        rows = out.loc[bad, ["method", "seed", "scenario_id"]].head(5)
        raise ValueError(f"{source}: non-finite final_error for {rows.to_dict('records')}")
    return out


def ordered_methods(methods: Sequence[str], preferred: Sequence[str]) -> list[str]:
    """``methods`` (unique) in ``preferred`` order, unknown ones after, alphabetically."""
    unique = list(dict.fromkeys(methods))
    known = [m for m in dict.fromkeys(preferred) if m in unique]
    return known + sorted(m for m in unique if m not in preferred)


def ordered_levels(factor: str, levels: Sequence) -> list:
    """Levels of a factor in presentation order (paper order for layouts and regimes)."""
    unique = list(dict.fromkeys(levels))
    if factor == "layout":
        return ordered_methods(unique, LAYOUT_ORDER)
    if factor == "regime":
        return ordered_methods(unique, REGIME_ORDER)
    return sorted(unique)


@dataclass(frozen=True)
class PairedOutcomes:
    """Outcomes aligned across methods for paired statistics.

    ``seeds`` (S,) training seeds; ``scenario_ids`` (N,); ``cells`` (N,) cell labels; ``base``
    (S, N) values of the base method; ``comparators`` (M, S, N), rows in ``comparator_names``
    order; ``outcome`` the record column (success is 0/1 float).
    """

    outcome: str
    base_name: str
    comparator_names: tuple[str, ...]
    seeds: np.ndarray
    scenario_ids: np.ndarray
    cells: np.ndarray
    base: np.ndarray
    comparators: np.ndarray

    @property
    def differences(self) -> np.ndarray:
        """(M, S, N) base minus comparator, per paired episode."""
        return self.base[None] - self.comparators


def _format_missing(keys: Sequence[tuple[int, str]], limit: int = 8) -> str:
    keys = sorted(keys)
    shown = ", ".join(f"{sid}" if seed == -1 else f"seed {seed}: {sid}" for seed, sid in keys[:limit])
    more = f" (and {len(keys) - limit} more)" if len(keys) > limit else ""
    return shown + more


def paired_outcomes(records: pd.DataFrame, base: str, comparators: Sequence[str],
                    outcome: str) -> PairedOutcomes:
    """Align ``outcome`` of ``base`` and each comparator on (seed, scenario_id).

    ``records``: validated per-episode records of ONE study. Every method must have exactly the
    same (seed, scenario_id) set as ``base``, and every seed the same scenario set (the
    hierarchical bootstrap nests the same cells in each seed); otherwise ``ValueError`` names the
    method and the unpaired scenario ids.
    """
    if outcome not in records.columns:
        raise ValueError(f"unknown outcome column {outcome!r}")
    methods = [base, *comparators]
    present = set(records["method"])
    absent = [m for m in methods if m not in present]
    if absent:
        raise ValueError(f"method(s) {absent} have no episodes; available: {sorted(present)}")
    by_method = {m: records[records["method"] == m].set_index(["seed", "scenario_id"]).sort_index()
                 for m in methods}
    base_keys = set(by_method[base].index)
    for method in comparators:
        keys = set(by_method[method].index)
        if keys != base_keys:
            problems = []
            if base_keys - keys:
                problems.append(f"method {method!r} lacks scenario(s) that {base!r} has: "
                                f"{_format_missing(list(base_keys - keys))}")
            if keys - base_keys:
                problems.append(f"method {base!r} lacks scenario(s) that {method!r} has: "
                                f"{_format_missing(list(keys - base_keys))}")
            raise ValueError("unpaired episodes; " + "; ".join(problems))
    base_frame = by_method[base]
    seeds = np.array(sorted(base_frame.index.get_level_values("seed").unique()))
    scenario_sets = {s: set(base_frame.loc[s].index) for s in seeds}
    all_scenarios = set().union(*scenario_sets.values())
    for s in seeds:
        lacking = all_scenarios - scenario_sets[s]
        if lacking:
            raise ValueError(f"seed {s} of method {base!r} lacks scenario(s) other seeds have: "
                             f"{_format_missing([(int(s), x) for x in lacking])}; the seed-wise "
                             f"bootstrap needs the same scenarios for every seed")
    scenario_ids = np.array(sorted(all_scenarios))
    index = pd.MultiIndex.from_product([seeds, scenario_ids], names=["seed", "scenario_id"])
    cells_by_seed = base_frame.loc[index, "cell"].to_numpy().reshape(seeds.size, scenario_ids.size)
    if (cells_by_seed != cells_by_seed[:1]).any():
        raise ValueError(f"method {base!r}: the same scenario_id has different cells across seeds")

    def values(method: str) -> np.ndarray:
        column = by_method[method].loc[index, outcome].to_numpy(dtype=np.float64)
        return column.reshape(seeds.size, scenario_ids.size)

    comparator_values = np.stack([values(m) for m in comparators]) if comparators else \
        np.empty((0, seeds.size, scenario_ids.size))
    return PairedOutcomes(outcome=outcome, base_name=base, comparator_names=tuple(comparators),
                          seeds=seeds, scenario_ids=scenario_ids, cells=cells_by_seed[0],
                          base=values(base), comparators=comparator_values)


def paired_effects(records: pd.DataFrame, base: str, comparators: Sequence[str],
                   outcomes: Sequence[str] = OUTCOMES, n_draws: int = 10_000, random: int = 0,
                   hierarchical: bool | None = None, level: float = 0.95) -> pd.DataFrame:
    """Base-minus-comparator paired effects, one row per (comparator, outcome).

    ``hierarchical`` None picks the seed-wise hierarchical bootstrap when the records hold more
    than one training seed, the cell-stratified one otherwise. Every (comparator, outcome) uses
    the same draws (``random`` seeds one generator per outcome). Columns: comparator, outcome,
    n_episodes, n_seeds, base_mean, comparator_mean, estimate (stratified mean of differences;
    m for final_error, proportion for success), ci_low, ci_high (NaN when not ``estimable``),
    estimable (every cell holds >= ``MIN_EPISODES_PER_CELL`` scenarios), wins, ties, losses
    (lower final error / higher success is a win), bootstrap ("stratified" or "hierarchical"),
    n_draws.
    """
    rows = []
    for outcome in outcomes:
        paired = paired_outcomes(records, base, comparators, outcome)
        use_hierarchical = paired.seeds.size > 1 if hierarchical is None else hierarchical
        diffs = paired.differences
        if use_hierarchical:
            replicates = hierarchical_bootstrap(diffs, paired.cells, n_draws, random)
        else:
            if paired.seeds.size != 1:
                raise ValueError(f"the cell-stratified bootstrap needs one seed, records hold "
                                 f"{paired.seeds.tolist()}; use hierarchical=True")
            replicates = stratified_bootstrap(diffs[:, 0], paired.cells, n_draws, random)
        intervals = _estimable_interval(replicates, paired.cells, level)
        estimable = interval_estimable(paired.cells)
        weights = cell_weights(paired.cells)
        lower_is_better = outcome != "success"
        for m, name in enumerate(paired.comparator_names):
            wins, ties, losses = win_tie_loss(diffs[m].ravel(), lower_is_better)
            rows.append({
                "comparator": name, "outcome": outcome, "n_episodes": diffs[m].size,
                "n_seeds": paired.seeds.size,
                "base_mean": float((paired.base @ weights).mean()),
                "comparator_mean": float((paired.comparators[m] @ weights).mean()),
                "estimate": float((diffs[m] @ weights).mean()),
                "ci_low": float(intervals[m, 0]), "ci_high": float(intervals[m, 1]),
                "estimable": estimable, "wins": wins, "ties": ties, "losses": losses,
                "bootstrap": "hierarchical" if use_hierarchical else "stratified", "n_draws": n_draws,
            })
    return pd.DataFrame(rows)


def _estimable_interval(replicates: np.ndarray, cells: np.ndarray, level: float) -> np.ndarray:
    """:func:`percentile_interval` of (..., n_draws), or NaN bounds when the design has a cell with
    fewer than ``MIN_EPISODES_PER_CELL`` episodes (see :func:`interval_estimable`)."""
    intervals = percentile_interval(replicates, level)
    return intervals if interval_estimable(cells) else np.full_like(intervals, np.nan)


def per_seed_estimates(records: pd.DataFrame, base: str, comparators: Sequence[str],
                       outcome: str = "final_error") -> pd.DataFrame:
    """Stratified mean of base-minus-comparator differences for each training seed.

    Returns a frame indexed by comparator with one column per seed (m for final error).
    """
    paired = paired_outcomes(records, base, comparators, outcome)
    estimates = paired.differences @ cell_weights(paired.cells)  # (M, S)
    return pd.DataFrame(estimates, index=list(paired.comparator_names),
                        columns=[int(s) for s in paired.seeds])


def closed_loop_summary(records: pd.DataFrame, methods: Sequence[str] | None = None) -> pd.DataFrame:
    """Descriptive per-method aggregates over all episodes (and seeds) of one study.

    Columns: method, n_episodes, successes, success_rate, collisions, collision_rate,
    final_error_mean (m), final_error_std (m, sample std), min_clearance_mean (m), and when
    present mean_error_mean (m), command_tv_mean.
    """
    methods = list(methods) if methods is not None else list(dict.fromkeys(records["method"]))
    rows = []
    for method in methods:
        group = records[records["method"] == method]
        if group.empty:
            raise ValueError(f"method {method!r} has no episodes")
        row = {
            "method": method, "n_episodes": len(group),
            "successes": int(group["success"].sum()), "success_rate": float(group["success"].mean()),
            "collisions": int(group["collision"].sum()),
            "collision_rate": float(group["collision"].mean()),
            "final_error_mean": float(group["final_error"].mean()),
            "final_error_std": float(group["final_error"].std(ddof=1)) if len(group) > 1 else np.nan,
            "min_clearance_mean": float(group["min_clearance"].mean()),
        }
        for column in ("mean_error", "command_tv"):
            if column in group.columns:
                row[f"{column}_mean"] = float(group[column].mean())
        rows.append(row)
    return pd.DataFrame(rows)


def stratified_summary(records: pd.DataFrame, base: str, comparators: Sequence[str],
                       factors: Sequence[str] = FACTORS, n_draws: int = 10_000,
                       random: int = 0) -> pd.DataFrame:
    """Per factor level (layout, Jerlov coefficient, regime): descriptive aggregates of every
    method and the paired effects of base minus each comparator within that level.

    One row per (factor, level, method). Columns: factor, level, method, n_episodes, successes,
    success_rate, final_error_mean, and for comparators delta_final_error, delta_final_error_low,
    delta_final_error_high, wins, ties, losses, delta_success, delta_success_low,
    delta_success_high (bootstrap over the level's cells only; bounds NaN when not estimable),
    estimable (comparators: whether those intervals exist). Base rows carry NaN deltas.
    """
    rows = []
    methods = [base, *comparators]
    for factor in factors:
        for level in ordered_levels(factor, records[factor].tolist()):
            subset = records[records[factor] == level]
            summary = closed_loop_summary(subset, methods).set_index("method")
            effects = paired_effects(subset, base, comparators, n_draws=n_draws, random=random) \
                if comparators else pd.DataFrame(columns=["comparator", "outcome"])
            for method in methods:
                row = {"factor": factor, "level": level, "method": method,
                       "n_episodes": int(summary.loc[method, "n_episodes"]),
                       "successes": int(summary.loc[method, "successes"]),
                       "success_rate": float(summary.loc[method, "success_rate"]),
                       "final_error_mean": float(summary.loc[method, "final_error_mean"])}
                for outcome in OUTCOMES:
                    match = effects[(effects["comparator"] == method) & (effects["outcome"] == outcome)]
                    key = f"delta_{outcome}"
                    if match.empty:
                        row.update({key: np.nan, f"{key}_low": np.nan, f"{key}_high": np.nan})
                        continue
                    effect = match.iloc[0]
                    row.update({key: effect["estimate"], f"{key}_low": effect["ci_low"],
                                f"{key}_high": effect["ci_high"], "estimable": bool(effect["estimable"])})
                    if outcome == "final_error":
                        row.update(wins=int(effect["wins"]), ties=int(effect["ties"]),
                                   losses=int(effect["losses"]))
                rows.append(row)
    return pd.DataFrame(rows)


def level_means(records: pd.DataFrame, methods: Sequence[str], factor: str = "jerlov",
                outcome: str = "final_error", n_draws: int = 10_000, random: int = 0,
                level: float = 0.95) -> pd.DataFrame:
    """Mean of ``outcome`` per method and factor level with a paired-cell bootstrap interval.

    Within each level the cells of that level are resampled (stratified bootstrap of the
    method's own values); all methods share the draws, so intervals are paired across methods.
    Methods must be paired (same episodes), else ``ValueError``. With several seeds the
    hierarchical bootstrap is used. Columns: method, level, mean, ci_low, ci_high (NaN when not
    estimable), estimable, n_episodes.
    """
    rows = []
    methods = list(methods)
    for value in ordered_levels(factor, records[factor].tolist()):
        subset = records[records[factor] == value]
        paired = paired_outcomes(subset, methods[0], methods[1:], outcome)
        stacked = np.concatenate([paired.base[None], paired.comparators])  # (M, S, N)
        if paired.seeds.size > 1:
            replicates = hierarchical_bootstrap(stacked, paired.cells, n_draws, random)
        else:
            replicates = stratified_bootstrap(stacked[:, 0], paired.cells, n_draws, random)
        intervals = _estimable_interval(replicates, paired.cells, level)
        estimable = interval_estimable(paired.cells)
        means = (stacked @ cell_weights(paired.cells)).mean(-1)
        for m, method in enumerate(methods):
            rows.append({"method": method, "level": value, "mean": float(means[m]),
                         "ci_low": float(intervals[m, 0]), "ci_high": float(intervals[m, 1]),
                         "estimable": estimable, "n_episodes": int(stacked[m].size)})
    return pd.DataFrame(rows)
