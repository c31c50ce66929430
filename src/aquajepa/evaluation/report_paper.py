"""The paper's published numbers, shown next to each reproduced table (to compare, not to copy).

Source: Gazzaev, Gavrilov and Muravyov, "AquaJEPA: An Action-Conditioned Multimodal JEPA Family
for Underwater Robot Dynamics" (IEEE conference draft, ``shared/paper/aquajepa.tex``); the
headline numbers are collected in ``shared/SPEC.md`` section 9, the rest are the tables and the
result paragraphs of the same paper, cited per entry. These constants are the only place the
paper's numbers appear in the toolkit; nothing computed by the report is read from here.
"""

from __future__ import annotations

from dataclasses import dataclass

PAPER_CITATION = ("Gazzaev, Gavrilov, Muravyov, “AquaJEPA: An Action-Conditioned Multimodal JEPA "
                  "Family for Underwater Robot Dynamics”, IEEE conference draft (shared/paper/aquajepa.tex)")


@dataclass(frozen=True)
class PaperTable:
    """One published table: ``source`` (where in the paper), ``columns`` (header, first = row
    label), ``rows`` keyed by our method name (or level) -> printed cells after the label."""

    source: str
    columns: tuple[str, ...]
    rows: dict[str, tuple[str, ...]]
    labels: dict[str, str]


# (estimate, ci_low, ci_high) of base minus comparator; W/T/L on final error. Table V.
PAPER_PAIRED_EFFECTS: dict[str, dict[str, tuple]] = {
    "reactive": {"final_error": (-0.756, -0.802, -0.710), "success": (0.500, 0.442, 0.558), "wtl": (117, 0, 3)},
    "state_only": {"final_error": (-0.189, -0.239, -0.140), "success": (0.125, 0.075, 0.183), "wtl": (84, 0, 36)},
    "supervised": {"final_error": (-0.095, -0.150, -0.041), "success": (0.033, -0.017, 0.083), "wtl": (69, 0, 51)},
    "recurrent": {"final_error": (-0.017, -0.063, 0.028), "success": (0.033, -0.008, 0.083), "wtl": (60, 0, 60)},
    "aquajepa_robust": {"final_error": (-0.148, -0.202, -0.095), "success": (0.058, 0.017, 0.108),
                        "wtl": (77, 0, 43)},
}
# Seed-wise: only the comparison against AquaJEPA-S is published (Sec. "Seed-wise AquaJEPA family
# analysis": 0.118 m reduction, hierarchical 95% CI 0.047-0.181 m, 219 of 360 wins; per seed
# 0.178, 0.077, 0.099 m). Ties and losses are not published.
PAPER_SEEDWISE_EFFECTS: dict[str, dict[str, tuple]] = {
    "aquajepa_s": {"final_error": (-0.118, -0.181, -0.047), "wtl": (219, None, None),
                   "per_seed": ((11, -0.178), (22, -0.077), (33, -0.099))},
}
# Table II (tab:prediction-ablation): (mean, std across three seeds) of the nominal five-step metrics.
PAPER_PREDICTION: dict[str, dict[str, tuple[float, float]]] = {
    "state_only": {"velocity_mae": (0.0029, 0.0001), "sonar_mae": (0.0107, 0.0004), "action_rank": (0.694, 0.064)},
    "aquajepa_base": {"velocity_mae": (0.0030, 0.0001), "sonar_mae": (0.0062, 0.0011), "action_rank": (0.647, 0.062)},
    "supervised": {"velocity_mae": (0.0023, 0.0000), "sonar_mae": (0.0038, 0.0001), "action_rank": (0.374, 0.073)},
    "recurrent": {"velocity_mae": (0.0024, 0.0001), "sonar_mae": (0.0039, 0.0003), "action_rank": (0.208, 0.028)},
    "aquajepa_robust": {"velocity_mae": (0.0032, 0.0002), "sonar_mae": (0.0070, 0.0018),
                        "action_rank": (0.634, 0.052)},
    "wo_ema": {"velocity_mae": (0.0031, 0.0003), "sonar_mae": (0.0105, 0.0008), "action_rank": (0.682, 0.072)},
    "wo_margin": {"velocity_mae": (0.0030, 0.0001), "sonar_mae": (0.0057, 0.0002), "action_rank": (0.573, 0.033)},
    "wo_masks": {"velocity_mae": (0.0032, 0.0001), "sonar_mae": (0.0063, 0.0005), "action_rank": (0.675, 0.051)},
    "wo_modality_dropout": {"velocity_mae": (0.0032, 0.0001), "sonar_mae": (0.0063, 0.0004),
                            "action_rank": (0.599, 0.057)},
}
# Table III (tab:corruption-ablation): future-velocity MAE (mean, std over three seeds) per condition.
PAPER_INTERVENTIONS: dict[str, dict[str, tuple[float, float]]] = {
    "aquajepa_robust": {"nominal": (0.0032, 0.0002), "camera_absent": (0.0032, 0.0002),
                        "camera_dvl_absent": (0.0037, 0.0001)},
    "wo_masks": {"nominal": (0.0032, 0.0001), "camera_absent": (0.0032, 0.0001),
                 "camera_dvl_absent": (0.0037, 0.0001)},
    "wo_modality_dropout": {"nominal": (0.0032, 0.0001), "camera_absent": (0.0088, 0.0023),
                            "camera_dvl_absent": (0.0090, 0.0023)},
}
# Stratified-results and dynamics-shift paragraphs: successes per level (60 episodes per regime,
# 30 per Jerlov coefficient, 40 per layout); base's mean final error per regime (m).
PAPER_JERLOV_LEVELS = (0.10, 0.15, 0.20, 0.25)
PAPER_VISIBILITY_EPISODES, PAPER_REGIME_EPISODES, PAPER_LAYOUT_EPISODES = 30, 60, 40
PAPER_VISIBILITY_SUCCESS: dict[str, tuple[int, ...]] = {"aquajepa_base": (23, 24, 22, 22),
                                                        "state_only": (20, 20, 17, 19)}
PAPER_REGIME_SUCCESS: dict[str, tuple[int, int]] = {  # (nominal, shifted), table column order
    "aquajepa_base": (60, 31), "state_only": (58, 18), "aquajepa_robust": (59, 25), "supervised": (59, 28),
    "recurrent": (59, 28)}
PAPER_BASE_REGIME_FINAL_ERROR = (0.261, 0.974)
PAPER_LAYOUT_SUCCESS: dict[str, dict[str, int]] = {
    "aquajepa_base": {"open_arc": 29, "east_corridor": 39, "north_slalom": 23},
    "state_only": {"open_arc": 21, "east_corridor": 32, "north_slalom": 23}}


def _fmt_mean_std(values: tuple[float, float], decimals: int) -> str:
    return f"{values[0]:.{decimals}f}±{values[1]:.{decimals}f}"


def _fmt_regime(method: str, index: int) -> str:
    text = f"{PAPER_REGIME_SUCCESS[method][index]}/{PAPER_REGIME_EPISODES}"
    return f"{text} ({PAPER_BASE_REGIME_FINAL_ERROR[index]:.3f})" if method == "aquajepa_base" else text


def _fmt_interval(values: tuple | None) -> str:
    if values is None:
        return "—"
    est, low, high = values
    return f"{est:+.3f} [{low:+.3f}, {high:+.3f}]"


def _fmt_wtl(values: tuple) -> str:
    return "/".join("—" if v is None else str(v) for v in values)


PAPER_FIGURES: dict[str, PaperTable] = {
    "closed_loop": PaperTable(
        source="Table “Closed-loop results across 120 paired environments” (tab:closed-loop); SPEC.md §9",
        columns=("Method", "Success", "Collision", "Final error ↓", "Clearance ↑"),
        rows={"reactive": ("31/120", "0.0%", "1.374", "1.223"),
              "state_only": ("76/120", "0.0%", "0.806", "0.629"),
              "aquajepa_base": ("91/120", "0.0%", "0.617", "0.542"),
              "supervised": ("87/120", "0.0%", "0.712", "0.479"),
              "recurrent": ("87/120", "0.0%", "0.634", "0.491"),
              "aquajepa_robust": ("84/120", "0.0%", "0.766", "0.560")},
        labels={}),
    "paired_effects": PaperTable(
        source="Table “Paired closed-loop effects” (tab:paired-effects), 10,000 cell-stratified draws",
        columns=("Comparator", "Δ final error [95% CI]", "W/T/L", "Δ success [95% CI]"),
        rows={m: (_fmt_interval(e["final_error"]), _fmt_wtl(e["wtl"]), _fmt_interval(e["success"]))
              for m, e in PAPER_PAIRED_EFFECTS.items()},
        labels={}),
    "stratified": PaperTable(
        source="Stratified-results paragraph (\\StratifiedResultParagraph) and the dynamics-shift paragraph",
        columns=("Level", "AquaJEPA-base", "State-only", "AquaJEPA-robust", "Supervised dynamics",
                 "Recurrent world model"),
        rows={**{f"jerlov {level:.2f}": (*(f"{PAPER_VISIBILITY_SUCCESS[m][i]}/{PAPER_VISIBILITY_EPISODES}"
                                             for m in PAPER_VISIBILITY_SUCCESS), "—", "—", "—")
                 for i, level in enumerate(PAPER_JERLOV_LEVELS)},
              **{f"regime {regime}": tuple(_fmt_regime(m, i) for m in PAPER_REGIME_SUCCESS)
                 for i, regime in enumerate(("nominal", "shifted"))},
              **{f"layout {layout}": (*(f"{PAPER_LAYOUT_SUCCESS[m][layout]}/{PAPER_LAYOUT_EPISODES}"
                                        for m in PAPER_LAYOUT_SUCCESS), "—", "—", "—")
                 for layout in ("open_arc", "east_corridor", "north_slalom")}},
        labels={}),
    "seedwise_family": PaperTable(
        source="Table “Single-checkpoint robustness across three training seeds” (tab:seedwise-family)",
        columns=("Method", "Success", "Final error ↓", "Collision"),
        rows={"aquajepa_base": ("219/360", "0.865", "0/360"),
              "aquajepa_c": ("197/360", "0.948", "1/360"),
              "aquajepa_s": ("202/360", "0.983", "1/360"),
              "state_only": ("196/360", "0.993", "0/360"),
              "supervised_nodrop": ("238/360", "0.712", "0/360"),
              "recurrent_nodrop": ("257/360", "0.710", "0/360")},
        labels={"supervised_nodrop": "Supervised dynamics", "recurrent_nodrop": "Recurrent world model"}),
    "seedwise_paired_effects": PaperTable(
        source="Seed-wise analysis paragraph (hierarchical paired 95% CI, 10,000 draws)",
        columns=("Comparator", "Δ final error [95% CI]", "W/T/L", "per seed 11 / 22 / 33"),
        rows={m: (_fmt_interval(e["final_error"]), _fmt_wtl(e["wtl"]),
                  " / ".join(f"{v:+.3f}" for _, v in e["per_seed"]))
              for m, e in PAPER_SEEDWISE_EFFECTS.items()},
        labels={}),
    "prediction": PaperTable(
        source="Table “Five-step held-out prediction” (tab:prediction-ablation); action ranks in SPEC.md §9",
        columns=("Method", "Velocity MAE ↓", "Sonar MAE ↓", "Action rank ↑"),
        rows={m: tuple(_fmt_mean_std(values[k], decimals) for k, decimals in
                       (("velocity_mae", 4), ("sonar_mae", 4), ("action_rank", 3)))
              for m, values in PAPER_PREDICTION.items()},
        labels={}),
    "sensor_interventions": PaperTable(
        source="Table “Future-velocity MAE under controlled sensor interventions” (tab:corruption-ablation); "
               "SPEC.md §9",
        columns=("Method", "Nominal", "Camera absent", "Camera+DVL absent"),
        rows={m: tuple(_fmt_mean_std(values[c], 4) for c in ("nominal", "camera_absent", "camera_dvl_absent"))
              for m, values in PAPER_INTERVENTIONS.items()},
        labels={"aquajepa_robust": "AquaJEPA-robust", "wo_masks": "robust w/o masks",
                "wo_modality_dropout": "robust w/o modality dropout"}),
}
