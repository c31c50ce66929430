"""The paper's headline claims C1-C6 checked on a run: our estimate with its 95 % interval, the
paper's value of the same quantity, and a verdict computed by :func:`stats.claim_verdict`.

Pure functions of the report's inputs (validated closed-loop records of one study each, prediction
metrics; any of them may be None): every claim is returned, a claim whose inputs are missing or too
small with "not estimable" and the reason. The report only renders what :func:`evaluate_claims`
returns. The estimands and rules are written in docs/evaluation.md ("Claims"):

* C1 AquaJEPA-base beats state-only in closed loop (ensemble study): paired success and final-error
  differences, cell-stratified bootstrap (Table V).
* C2 modality dropout makes AquaJEPA-robust robust to camera loss: robust minus w/o modality
  dropout, five-step velocity MAE, camera absent and camera + DVL absent (Table III).
* C3 the action margin raises action rank: w/o action margin minus robust (its parent in
  ``models/registry.py``), nominal action rank (Table II).
* C4 supervised dynamics has the lowest short-horizon velocity MAE yet is not the best closed-loop
  controller: (a) supervised minus the lowest other Table II method's nominal velocity MAE, (b)
  supervised minus the best other ensemble controller's success.
* C5 AquaJEPA-base beats AquaJEPA-S in the seed-wise study: paired final-error difference,
  hierarchical bootstrap.
* C6 the dynamics shift is the stronger disturbance: shifted-minus-nominal success minus
  turbid-minus-clear success, per controller with published numbers (base, state-only).

Prediction-metric claims (C2, C3, C4a) are differences per training seed (both models trained with
the same seed) summarized by a paired Student-t interval over seeds
(:func:`stats.seed_mean_interval`); with fewer than two shared seeds they are not estimable.

A claim with several parts is a conjunction (:func:`combine_verdicts`): reproduced only when every
part is, contradicted when any part is, otherwise not estimable when a part is, else inconclusive.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from aquajepa.evaluation import stats, tables
from aquajepa.evaluation.report_paper import (
    PAPER_INTERVENTIONS,
    PAPER_JERLOV_LEVELS,
    PAPER_PAIRED_EFFECTS,
    PAPER_PREDICTION,
    PAPER_REGIME_EPISODES,
    PAPER_REGIME_SUCCESS,
    PAPER_SEEDWISE_EFFECTS,
    PAPER_VISIBILITY_EPISODES,
    PAPER_VISIBILITY_SUCCESS,
)

BASE = stats.BASE_METHOD
ROBUST = "aquajepa_robust"
NOT_ESTIMABLE = "not estimable"
DISTURBANCE_METHODS = tuple(m for m in PAPER_REGIME_SUCCESS if m in PAPER_VISIBILITY_SUCCESS)  # base, state-only


@dataclass(frozen=True)
class ClaimPart:
    """One estimated quantity of a claim.

    ``quantity`` says what is differenced and in which direction (units in parentheses);
    ``estimate``, ``low``, ``high`` our value and 95 % interval (NaN when not estimable);
    ``paper`` the paper's value of the same quantity (its sign decides the verdict) and
    ``paper_text`` how the paper reports it; ``interval`` how our interval was made; ``detail``
    the run's context (the two means, the comparator chosen); ``reason`` why the part is not
    estimable ("" when it is); ``decimals`` for printing.
    """

    quantity: str
    estimate: float
    low: float
    high: float
    paper: float
    paper_text: str
    interval: str = ""
    detail: str = ""
    reason: str = ""
    decimals: int = 3

    def __post_init__(self) -> None:
        if not self.reason and not all(math.isfinite(v) for v in (self.estimate, self.low, self.high)):
            raise ValueError(f"{self.quantity}: a part without an interval must say why (reason)")

    @property
    def verdict(self) -> str:
        """:func:`stats.claim_verdict` of the estimate, or "not estimable" with a reason."""
        if self.reason:
            return NOT_ESTIMABLE
        return stats.claim_verdict(self.estimate, self.low, self.high, self.paper)

    @property
    def estimate_text(self) -> str:
        """``-0.189 [-0.239, -0.140]``; ``+0.125 [n/e]`` without an interval; an em dash without an estimate."""
        if not math.isfinite(self.estimate):
            return tables.MISSING
        return tables.fmt_interval(self.estimate, self.low, self.high, self.decimals)


@dataclass(frozen=True)
class Claim:
    """One of the paper's claims: ``key`` (C1-C6), ``statement`` (as the paper makes it) and its parts."""

    key: str
    statement: str
    parts: tuple[ClaimPart, ...]

    @property
    def verdict(self) -> str:
        return combine_verdicts([p.verdict for p in self.parts])


def combine_verdicts(verdicts: Sequence[str]) -> str:
    """The verdict of a conjunction of parts: contradicted if any part is, else not estimable if any
    part is, reproduced if every part is, inconclusive otherwise."""
    if not verdicts:
        raise ValueError("a claim needs at least one part")
    unknown = sorted(set(verdicts) - set(stats.CLAIM_VERDICTS))
    if unknown:
        raise ValueError(f"unknown verdict(s) {unknown}")
    for verdict in ("contradicted", NOT_ESTIMABLE):
        if verdict in verdicts:
            return verdict
    return "reproduced" if all(v == "reproduced" for v in verdicts) else "inconclusive"


# --------------------------------------------------------------------------- helpers


def _label(method: str) -> str:
    return tables.method_label(method)


def _missing_part(quantity: str, paper: float, paper_text: str, reason: str, decimals: int = 3) -> ClaimPart:
    nan = float("nan")
    return ClaimPart(quantity, nan, nan, nan, paper, paper_text, reason=reason, decimals=decimals)


def _paper_interval(values: tuple[float, float, float], decimals: int = 3, note: str = "") -> str:
    estimate, low, high = values
    text = tables.fmt_interval(estimate, low, high, decimals)
    return f"{text} ({note})" if note else text


def _records_reason(records: pd.DataFrame | None, study: str, methods: Sequence[str]) -> str:
    """Why ``records`` cannot estimate a claim on ``methods`` ("" when they can)."""
    if records is None:
        return f"the run has no {study} closed-loop study"
    absent = [m for m in methods if m not in set(records["method"])]
    if absent:
        return f"the {study} study has no {', '.join(_label(m) for m in absent)} episodes"
    return ""


def _no_interval_reason(n_episodes: int) -> str:
    return (f"fewer than {stats.MIN_EPISODES_PER_CELL} episodes in some factor cell ({n_episodes} episodes in all): "
            "no bootstrap interval")


_BOOTSTRAP_NAMES = {"stratified": "cell-stratified", "hierarchical": "hierarchical"}
_OUTCOME_UNITS = {"final_error": "Δ final error (m)", "success": "Δ success (proportion)"}


def paired_effect_part(effect: Mapping, paper: tuple[float, float, float], quantity: str,
                       paper_note: str = "") -> ClaimPart:
    """A part from one row of :func:`stats.paired_effects` (base minus comparator) and the paper's
    (estimate, low, high) of the same difference."""
    estimable = bool(effect["estimable"]) and math.isfinite(effect["ci_low"])
    decimals = 3
    detail = (f"{effect['base_mean']:.{decimals}f} vs {effect['comparator_mean']:.{decimals}f}; "
              f"W/T/L {int(effect['wins'])}/{int(effect['ties'])}/{int(effect['losses'])}")
    return ClaimPart(
        quantity=quantity, estimate=float(effect["estimate"]),
        low=float(effect["ci_low"]) if estimable else float("nan"),
        high=float(effect["ci_high"]) if estimable else float("nan"),
        paper=paper[0], paper_text=_paper_interval(paper, decimals, paper_note),
        interval=(f"{_BOOTSTRAP_NAMES.get(effect['bootstrap'], effect['bootstrap'])} paired bootstrap, "
                  f"{int(effect['n_draws']):,} draws, {int(effect['n_episodes'])} paired episodes"),
        detail=detail, reason="" if estimable else _no_interval_reason(int(effect["n_episodes"])),
        decimals=decimals)


def agreement_parts(effects: pd.DataFrame,
                    published: Mapping[str, Mapping[str, tuple]]) -> list[tuple[str, ClaimPart]]:
    """(comparator, part) for every row of :func:`stats.paired_effects` whose comparator and outcome
    the paper publishes (``published``: comparator -> outcome -> (estimate, low, high))."""
    out = []
    for _, effect in effects.iterrows():
        paper = published.get(effect["comparator"], {}).get(effect["outcome"])
        if paper is None:
            continue
        quantity = f"{_OUTCOME_UNITS.get(effect['outcome'], effect['outcome'])}, {_label(BASE)} − " \
                   f"{_label(effect['comparator'])}"
        out.append((effect["comparator"], paired_effect_part(effect, paper, quantity)))
    return out


def seed_difference_part(metrics: pd.DataFrame | None, method: str, other: str, condition: str, metric: str,
                         quantity: str, paper: float, paper_text: str, decimals: int = 4) -> ClaimPart:
    """``method`` minus ``other`` in a prediction metric under ``condition``, per shared training
    seed, with the paired Student-t interval over seeds (:func:`stats.seed_mean_interval`)."""
    def missing(reason: str) -> ClaimPart:
        return _missing_part(quantity, paper, paper_text, reason, decimals)

    if metrics is None:
        return missing("the run has no prediction metrics")
    rows = metrics[metrics["condition"] == condition]
    absent = [m for m in (method, other) if m not in set(rows["method"])]
    if absent:
        return missing(f"the prediction metrics have no {', '.join(_label(m) for m in absent)} rows "
                       f"under condition {condition!r}")
    ours = rows[rows["method"] == method].set_index("seed")[metric].astype(float)
    theirs = rows[rows["method"] == other].set_index("seed")[metric].astype(float)
    seeds = sorted(set(ours.index) & set(theirs.index))
    if not seeds:
        return missing(f"{_label(method)} and {_label(other)} share no training seed")
    a, b = ours.loc[seeds].to_numpy(), theirs.loc[seeds].to_numpy()
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        return missing(f"non-finite {metric} for {_label(method)} or {_label(other)} ({condition})")
    estimate, low, high = stats.seed_mean_interval(a - b)
    reason = "" if len(seeds) >= 2 else (
        f"one training seed ({seeds[0]}) shared by {_label(method)} and {_label(other)}: an interval over "
        "seeds needs at least 2")
    return ClaimPart(quantity, estimate, low, high, paper, paper_text,
                     interval=f"paired Student-t over {len(seeds)} training seed(s)",
                     detail=f"{a.mean():.{decimals}f} vs {b.mean():.{decimals}f} (seeds {', '.join(map(str, seeds))})",
                     reason=reason, decimals=decimals)


def _paper_difference(a: float, b: float, decimals: int, other: str = "") -> tuple[float, str]:
    """The paper's value ``a - b`` of a difference of two published means, and how to print it."""
    value = round(a - b, decimals + 2)  # no float noise in the printed or compared value
    return value, f"{value:+.{decimals}f} ({a:.{decimals}f} vs {other + ' ' if other else ''}{b:.{decimals}f})"


# --------------------------------------------------------------------------- claims


def claim_c1(ensemble: pd.DataFrame | None, n_draws: int = 10_000, random: int = 0) -> Claim:
    """C1: AquaJEPA-base minus state-only, paired success and final error (ensemble study)."""
    statement = ("AquaJEPA-base beats state-only control in closed loop: higher paired success and lower "
                 "paired final error (ensemble study).")
    paper = PAPER_PAIRED_EFFECTS["state_only"]
    outcomes = ("success", "final_error")
    quantities = {o: f"{_OUTCOME_UNITS[o]}, {_label(BASE)} − {_label('state_only')}" for o in outcomes}
    reason = _records_reason(ensemble, "ensemble", (BASE, "state_only"))
    if reason:
        parts = [_missing_part(quantities[o], paper[o][0], _paper_interval(paper[o]), reason) for o in outcomes]
        return Claim("C1", statement, tuple(parts))
    effects = stats.paired_effects(ensemble, BASE, ["state_only"], outcomes=outcomes, n_draws=n_draws,
                                   random=random)
    parts = [paired_effect_part(effect, paper[effect["outcome"]], quantities[effect["outcome"]])
             for _, effect in effects.iterrows()]
    return Claim("C1", statement, tuple(parts))


def claim_c2(metrics: pd.DataFrame | None) -> Claim:
    """C2: robust minus w/o modality dropout, five-step velocity MAE with the camera (and DVL) absent."""
    statement = ("Modality dropout protects AquaJEPA-robust against sensor loss: lower five-step velocity MAE "
                 "than its w/o-modality-dropout ablation with the camera absent and with camera + DVL absent.")
    parts = []
    for condition in ("camera_absent", "camera_dvl_absent"):
        paper, paper_text = _paper_difference(PAPER_INTERVENTIONS[ROBUST][condition][0],
                                              PAPER_INTERVENTIONS["wo_modality_dropout"][condition][0], 4)
        quantity = (f"velocity MAE, {_label(ROBUST)} − {_label('wo_modality_dropout')}, "
                    f"{tables.CONDITION_LABELS[condition]} (m/s)")
        parts.append(seed_difference_part(metrics, ROBUST, "wo_modality_dropout", condition, "velocity_mae",
                                          quantity, paper, paper_text, decimals=5))
    return Claim("C2", statement, tuple(parts))


def claim_c3(metrics: pd.DataFrame | None) -> Claim:
    """C3: w/o action margin minus its parent AquaJEPA-robust, nominal action rank."""
    statement = "Removing the action margin from AquaJEPA-robust lowers the held-out action rank."
    paper, paper_text = _paper_difference(PAPER_PREDICTION["wo_margin"]["action_rank"][0],
                                          PAPER_PREDICTION[ROBUST]["action_rank"][0], 3)
    quantity = f"action rank, {_label('wo_margin')} − {_label(ROBUST)}, nominal"
    return Claim("C3", statement, (seed_difference_part(metrics, "wo_margin", ROBUST, "nominal", "action_rank",
                                                        quantity, paper, paper_text, decimals=3),))


def _lowest_other(metrics: pd.DataFrame, method: str, metric: str, candidates: Sequence[str]) -> str | None:
    """The candidate other than ``method`` with the lowest mean nominal ``metric`` over its seeds."""
    nominal = metrics[(metrics["condition"] == "nominal") & metrics["method"].isin(candidates)
                      & (metrics["method"] != method)]
    if nominal.empty:
        return None
    means = nominal.groupby("method")[metric].mean()
    order = {m: i for i, m in enumerate(candidates)}  # ties: the paper's table order
    return min(means.index, key=lambda m: (means[m], order.get(m, len(order))))


def _best_other_controller(records: pd.DataFrame, method: str) -> str | None:
    """The ensemble controller other than ``method`` with the highest success rate (ties: the lower
    mean final error, then the study's order)."""
    others = [m for m in stats.ordered_methods(records["method"].tolist(), tables.ENSEMBLE_ORDER) if m != method]
    if not others:
        return None
    summary = stats.closed_loop_summary(records, others).set_index("method")
    return min(others, key=lambda m: (-summary.loc[m, "success_rate"], summary.loc[m, "final_error_mean"],
                                      others.index(m)))


def claim_c4(metrics: pd.DataFrame | None, ensemble: pd.DataFrame | None, n_draws: int = 10_000,
             random: int = 0) -> Claim:
    """C4: supervised dynamics' velocity MAE minus the lowest other's (Table II methods), and its
    success minus the best other ensemble controller's."""
    statement = ("Supervised dynamics attains the lowest short-horizon velocity MAE yet is not the best "
                 "closed-loop controller: short-horizon MAE alone does not decide the closed-loop ordering.")
    candidates = tables.PREDICTION_ORDER
    paper_best = min((m for m in PAPER_PREDICTION if m != "supervised"),
                     key=lambda m: PAPER_PREDICTION[m]["velocity_mae"][0])
    paper_mae, paper_mae_text = _paper_difference(PAPER_PREDICTION["supervised"]["velocity_mae"][0],
                                                  PAPER_PREDICTION[paper_best]["velocity_mae"][0], 4,
                                                  _label(paper_best))
    best = _lowest_other(metrics, "supervised", "velocity_mae", candidates) if metrics is not None else None
    if best is None:
        reason = ("the run has no prediction metrics" if metrics is None else
                  "the prediction metrics hold no Table II method besides supervised dynamics")
        mae = _missing_part("nominal velocity MAE, supervised dynamics − lowest other Table II method (m/s)",
                            paper_mae, paper_mae_text, reason, decimals=5)
    else:
        quantity = (f"nominal velocity MAE, {_label('supervised')} − {_label(best)} "
                    "(lowest of the other Table II methods) (m/s)")
        mae = seed_difference_part(metrics, "supervised", best, "nominal", "velocity_mae", quantity,
                                   paper_mae, paper_mae_text, decimals=5)
    # Table V publishes base minus supervised; C4 reads it from supervised's side.
    base_minus = PAPER_PAIRED_EFFECTS["supervised"]["success"]
    paper_success = (-base_minus[0], -base_minus[2], -base_minus[1])
    paper_success_text = _paper_interval(paper_success, note=f"vs {_label(BASE)}, the paper's best")
    reason = _records_reason(ensemble, "ensemble", ("supervised",))
    best_controller = None if reason or ensemble is None else _best_other_controller(ensemble, "supervised")
    if ensemble is None or best_controller is None:
        success = _missing_part("Δ success, supervised dynamics − best other controller (proportion)",
                                paper_success[0], paper_success_text,
                                reason or "the ensemble study has no controller besides supervised dynamics")
    else:
        effect = stats.paired_effects(ensemble, "supervised", [best_controller], outcomes=("success",),
                                      n_draws=n_draws, random=random).iloc[0]
        quantity = (f"Δ success, {_label('supervised')} − {_label(best_controller)} "
                    "(the best other controller by success) (proportion)")
        success = paired_effect_part(effect, paper_success, quantity,
                                     paper_note=f"vs {_label(BASE)}, the paper's best")
    return Claim("C4", statement, (mae, success))


def claim_c5(seedwise: pd.DataFrame | None, n_draws: int = 10_000, random: int = 0) -> Claim:
    """C5: seed-wise AquaJEPA-base minus AquaJEPA-S final error (hierarchical bootstrap)."""
    statement = ("In the seed-wise study of single checkpoints, AquaJEPA-base has lower final error than the "
                 "sonar-only AquaJEPA-S (hierarchical over training seeds and scenarios).")
    paper = PAPER_SEEDWISE_EFFECTS["aquajepa_s"]["final_error"]
    quantity = f"{_OUTCOME_UNITS['final_error']}, {_label(BASE)} − {_label('aquajepa_s')}, seed-wise"
    reason = _records_reason(seedwise, "seed-wise", (BASE, "aquajepa_s"))
    if reason:
        return Claim("C5", statement, (_missing_part(quantity, paper[0], _paper_interval(paper), reason),))
    effect = stats.paired_effects(seedwise, BASE, ["aquajepa_s"], outcomes=("final_error",), n_draws=n_draws,
                                  random=random, hierarchical=True).iloc[0]
    return Claim("C5", statement, (paired_effect_part(effect, paper, quantity),))


@dataclass(frozen=True)
class DisturbanceContrast:
    """Success contrasts of one controller (proportions): ``shift`` = shifted minus nominal, averaged
    over the (layout, Jerlov) pairs; ``visibility`` = most turbid minus clearest Jerlov level,
    averaged over the (layout, regime) pairs; ``difference`` = shift - visibility with its
    cell-stratified bootstrap interval (NaN when a cell holds fewer than two episodes)."""

    shift: float
    visibility: float
    difference: float
    low: float
    high: float
    jerlov: tuple[float, float]
    n_episodes: int
    estimable: bool


def disturbance_contrast(records: pd.DataFrame, method: str, n_draws: int = 10_000, random: int = 0,
                         level: float = 0.95) -> DisturbanceContrast:
    """Shift and visibility effects on ``method``'s success in one study (one training seed).

    The contrasts are linear in the cell means of success, so each is the equal-weight cell mean of
    per-episode values scaled by ``C * w_cell`` and the cell-stratified bootstrap
    (:func:`stats.stratified_bootstrap`, replicates resampled within each cell) gives its interval.
    The replicate index pairs nothing across cells (every scenario's world is drawn from its whole
    id), so cells are compared by their means. Raises ``ValueError`` naming what the design lacks.
    """
    group = records[records["method"] == method]
    if group.empty:
        raise ValueError(f"no {_label(method)} episodes")
    if group["seed"].nunique() != 1:
        raise ValueError(f"{_label(method)}: one training seed expected, got {sorted(group['seed'].unique())}")
    if not {"nominal", "shifted"} <= set(group["regime"]):
        raise ValueError(f"{_label(method)}: episodes in both dynamics regimes are needed, got "
                         f"{sorted(set(group['regime']))}")
    jerlovs = sorted(set(group["jerlov"]))
    if len(jerlovs) < 2:
        raise ValueError(f"{_label(method)}: at least two Jerlov levels are needed, got {jerlovs}")
    clear, turbid = jerlovs[0], jerlovs[-1]
    cells = group.groupby("cell")[["layout", "jerlov", "regime"]].first()
    for key, block in cells.groupby(["layout", "jerlov"]):
        if set(block["regime"]) != {"nominal", "shifted"}:
            raise ValueError(f"{_label(method)}: layout/Jerlov {key} lacks a dynamics regime")
    lr_levels = cells[cells["jerlov"].isin([clear, turbid])].groupby(["layout", "regime"])["jerlov"]
    if any(set(levels) != {clear, turbid} for _, levels in lr_levels):
        raise ValueError(f"{_label(method)}: not every layout/regime has Jerlov {clear:.2f} and {turbid:.2f}")
    n_lj = len(cells.groupby(["layout", "jerlov"]))
    n_lr = len(lr_levels)
    shift_w = np.where(cells["regime"] == "shifted", 1.0, -1.0) / n_lj
    vis_w = (np.where(cells["jerlov"] == turbid, 1.0, 0.0) - np.where(cells["jerlov"] == clear, 1.0, 0.0)) / n_lr
    weights = pd.DataFrame({"shift": shift_w, "visibility": vis_w}, index=cells.index)
    weights["difference"] = weights["shift"] - weights["visibility"]
    labels = group["cell"].to_numpy()
    scale = len(cells) * weights.loc[labels].to_numpy().T  # (3, N): C * w of each episode's cell
    values = scale * group["success"].to_numpy(dtype=np.float64)
    estimates = stats.stratified_mean(values, labels)
    estimable = stats.interval_estimable(labels)
    if estimable:
        low, high = stats.percentile_interval(stats.stratified_bootstrap(values[2], labels, n_draws, random), level)
    else:
        low = high = float("nan")
    return DisturbanceContrast(shift=float(estimates[0]), visibility=float(estimates[1]),
                               difference=float(estimates[2]), low=float(low), high=float(high),
                               jerlov=(float(clear), float(turbid)), n_episodes=len(group), estimable=estimable)


def _paper_disturbance(method: str) -> tuple[float, str]:
    nominal, shifted = PAPER_REGIME_SUCCESS[method]
    visibility = PAPER_VISIBILITY_SUCCESS[method]
    shift = (shifted - nominal) / PAPER_REGIME_EPISODES
    turbid = (visibility[-1] - visibility[0]) / PAPER_VISIBILITY_EPISODES
    value = round(shift - turbid, 6)
    return value, (f"{value:+.3f} (shift {shift:+.3f}: {nominal} → {shifted} of {PAPER_REGIME_EPISODES}; "
                   f"visibility {turbid:+.3f}: {visibility[0]} → {visibility[-1]} of {PAPER_VISIBILITY_EPISODES} "
                   f"from Jerlov {PAPER_JERLOV_LEVELS[0]:.2f} to {PAPER_JERLOV_LEVELS[-1]:.2f})")


def claim_c6(ensemble: pd.DataFrame | None, n_draws: int = 10_000, random: int = 0) -> Claim:
    """C6: the dynamics shift lowers success more than the worst visibility, for each controller the
    paper gives both numbers of (base, state-only)."""
    statement = ("The dynamics shift is the stronger disturbance: it lowers closed-loop success more than going "
                 "from the clearest to the most turbid water does (ensemble study).")
    parts = []
    for method in DISTURBANCE_METHODS:
        paper, paper_text = _paper_disturbance(method)
        quantity = (f"Δ success shifted − nominal, minus Δ success turbid − clear, {_label(method)} (proportion)")
        reason = _records_reason(ensemble, "ensemble", (method,))
        if reason:
            parts.append(_missing_part(quantity, paper, paper_text, reason))
            continue
        try:
            contrast = disturbance_contrast(ensemble, method, n_draws, random)
        except ValueError as error:
            parts.append(_missing_part(quantity, paper, paper_text, str(error)))
            continue
        clear, turbid = contrast.jerlov
        parts.append(ClaimPart(
            quantity=quantity.replace("turbid − clear", f"Jerlov {turbid:.2f} − {clear:.2f}"),
            estimate=contrast.difference, low=contrast.low, high=contrast.high, paper=paper, paper_text=paper_text,
            interval=f"cell-stratified bootstrap, {n_draws:,} draws, {contrast.n_episodes} episodes",
            detail=f"shift {contrast.shift:+.3f}, visibility {contrast.visibility:+.3f}",
            reason="" if contrast.estimable else _no_interval_reason(contrast.n_episodes)))
    return Claim("C6", statement, tuple(parts))


def evaluate_claims(ensemble: pd.DataFrame | None, seedwise: pd.DataFrame | None, metrics: pd.DataFrame | None,
                    n_draws: int = 10_000, random: int = 0) -> list[Claim]:
    """Every claim C1-C6 from the run's inputs (each may be None: its claims are then not estimable)."""
    return [claim_c1(ensemble, n_draws, random), claim_c2(metrics), claim_c3(metrics),
            claim_c4(metrics, ensemble, n_draws, random), claim_c5(seedwise, n_draws, random),
            claim_c6(ensemble, n_draws, random)]


def claims_table(claims: Sequence[Claim]) -> tables.Table:
    """The claims as a :class:`tables.Table` (``claims.csv|md|tex``): one row per part, one labelled
    group per claim carrying the claim's verdict."""
    data: list[dict] = []
    display: list[dict] = []
    groups: list[tuple[str, int]] = []
    for claim in claims:
        groups.append((f"{claim.key}: {claim.statement} Verdict: {claim.verdict}", len(display)))
        for part in claim.parts:
            data.append({"claim": claim.key, "statement": claim.statement, "claim_verdict": claim.verdict,
                         "quantity": part.quantity, "estimate": part.estimate, "ci_low": part.low,
                         "ci_high": part.high, "interval": part.interval, "detail": part.detail,
                         "paper": part.paper, "paper_text": part.paper_text, "verdict": part.verdict,
                         "reason": part.reason})
            display.append({"Claim": claim.key, "Quantity": part.quantity, "This run [95% CI]": part.estimate_text,
                            "Paper": part.paper_text,
                            "Verdict": f"{part.verdict}: {part.reason}" if part.reason else part.verdict})
    return tables.Table("claims", "The paper's claims checked on this run: our estimate with its 95% interval, "
                        "the paper's value, and the computed verdict (docs/evaluation.md).",
                        pd.DataFrame(data), pd.DataFrame(display), groups=tuple(groups))
