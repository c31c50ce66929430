"""One self-contained HTML report of a run: every table and figure next to the paper's numbers.

The page opens with the paper's claims C1-C6 and their computed verdicts (:mod:`.claims`), then
prediction, closed-loop, seed-wise and trajectory sections, and closes with the run's provenance
(directory, status, times, stages, inputs, configuration, versions), folded.

Run directory layout read (every input optional; a missing one turns its section into a clear
"missing" note, and :func:`write_report` raises :class:`ReportInputError` only when none of the
result inputs exists)::

    RUN_DIR/
      manifest.json                      run status, times, configuration and versions (pipeline
                                         manifest, docs/pipeline.md; any JSON object is shown as found)
      closed_loop/ensemble.parquet       per-episode records, study "ensemble" (seed = -1)
      closed_loop/seedwise.parquet       per-episode records, study "seedwise" (seeds 11, 22, 33)
      prediction/metrics.parquet         one row per (method, seed, condition): velocity_mae,
                                         sonar_mae, latent_cosine_error, action_rank,
                                         no_action_gap (``metrics.csv`` is accepted as well)
      closed_loop/trajectories/*.json    trajectory overviews, one scenario per file:
                                         {"scenario_id": str, "goal": [x, y, z],
                                          "start": [x, y, z] (optional), "goal_radius": m (optional),
                                          "obstacles": [[x, y, radius], ...] or
                                                       [{"center": [x, y], "size": [w, h]}, ...],
                                          "trajectories": {method: [[x, y, z], ...]}}
      closed_loop/trajectories/*.npz     the same as arrays: goal (3,), start (3,) optional,
                                         obstacles (M, 3) [x, y, radius], traj_<method> (T, 3)
      closed_loop/trajectories/<method>/seed<S>/<scenario>.npz
                                         or per-episode trajectories exactly as the closed-loop
                                         stage saves them (``shards/`` of a study: arrays
                                         position (T, 3), goal (3,), scenario_json); episodes with
                                         the same file name are drawn together, obstacles rebuilt
                                         from the scenario's layout

Per-episode records follow ``docs/interfaces.md``; Parquet (or ``.csv`` beside it) is read.

Written (atomically: built in a temporary folder, then swapped in)::

    RUN_DIR/report/index.html            images embedded as base64 data URIs; opens offline
    RUN_DIR/report/tables/<name>.csv|md|tex
    RUN_DIR/report/figures/<name>.png|pdf

(or the same under an explicit ``out_dir``, e.g. a pipeline job's work folder, which is then
written in place with index.html last).
"""

from __future__ import annotations

import base64
import hashlib
import html
import json
import platform
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pandas as pd

from aquajepa.atomic import atomic_write_text, make_temporary_dir
from aquajepa.benchmark.scenes import episode_label, overview_obstacle, read_scene
from aquajepa.evaluation import claims, figures, stats, tables
from aquajepa.evaluation.report_calibration import calibration_section
from aquajepa.evaluation.report_paper import (
    PAPER_CITATION,
    PAPER_FIGURES,
    PAPER_PAIRED_EFFECTS,
    PAPER_SEEDWISE_EFFECTS,
    PaperTable,
)
from aquajepa.facts import SUCCESS_RADIUS

ENSEMBLE_PATH = Path("closed_loop/ensemble.parquet")
SEEDWISE_PATH = Path("closed_loop/seedwise.parquet")
PREDICTION_PATH = Path("prediction/metrics.parquet")
TRAJECTORY_DIR = Path("closed_loop/trajectories")
MANIFEST_PATH = Path("manifest.json")
REPORT_DIR = "report"
MAX_TRAJECTORY_FIGURES = 12
NON_LEARNED = ("reactive",)


class ReportInputError(FileNotFoundError):
    """None of the report's result inputs exists in the run directory."""


@dataclass
class Section:
    """One part of the page: ``blocks`` are HTML fragments; ``missing`` explains an absent input."""

    key: str
    title: str
    blocks: list[str] = field(default_factory=list)
    missing: str | None = None


@dataclass
class _Context:
    run_dir: Path
    out_dir: Path
    n_draws: int
    seed: int
    source_run_dir: Path | None = None  # the run the report describes, when run_dir is a staging copy
    inputs: list[dict] = field(default_factory=list)
    not_estimable: bool = False  # some study has a cell with < 2 episodes (explained once on the page)

    def table(self, table: tables.Table, paper: PaperTable | None = None, note: str = "") -> str:
        """Write the table's files; return its HTML block (with the paper's table beside it)."""
        tables.write_table(table, self.out_dir / "tables")
        links = " · ".join(f'<a href="tables/{table.name}.{ext}">{ext.upper()}</a>' for ext in ("csv", "md", "tex"))
        ours = (f'<div class="ours"><h4>This run</h4>{table_html(table)}'
                f'<p class="files">{links}</p></div>')
        theirs = ""
        if paper is not None:
            theirs = (f'<div class="paper"><h4>Paper</h4>{paper_table_html(paper)}'
                      f'<p class="source">Source: {html.escape(paper.source)}</p></div>')
        note_html = f'<div class="note">{note}</div>' if note else ""
        return (f'<figure class="table" id="table-{table.name}"><figcaption>{html.escape(table.caption)}'
                f'</figcaption><div class="pair">{ours}{theirs}</div>{note_html}</figure>')

    def figure(self, name: str, caption: str, draw: Callable[[Path], list[Path]]) -> str:
        """Draw a figure into figures/<name>.png|pdf; return its HTML block (PNG embedded)."""
        png, _ = draw(self.out_dir / "figures" / name)
        data = base64.b64encode(png.read_bytes()).decode("ascii")
        return (f'<figure class="plot" id="figure-{name}"><img alt="{html.escape(caption)}" '
                f'src="data:image/png;base64,{data}"><figcaption>{html.escape(caption)} '
                f'(<a href="figures/{name}.pdf">PDF</a>)</figcaption></figure>')


# --------------------------------------------------------------------------- HTML helpers


def _cells_html(row, bold_columns: set[int], tag: str = "td") -> str:
    out = []
    for c, value in enumerate(row):
        text = html.escape(str(value))
        out.append(f"<{tag}><b>{text}</b></{tag}>" if c in bold_columns else f"<{tag}>{text}</{tag}>")
    return "".join(out)


def table_html(table: tables.Table) -> str:
    """HTML rendering of a :class:`~aquajepa.evaluation.tables.Table` (groups and bold kept)."""
    columns = list(table.display.columns)
    group_at = {row: label for label, row in table.groups}
    body = []
    for r, row in enumerate(table.display.itertuples(index=False)):
        if r in group_at:
            body.append(f'<tr class="group"><td colspan="{len(columns)}">{html.escape(group_at[r])}</td></tr>')
        body.append("<tr>" + _cells_html(row, {c for rr, c in table.bold if rr == r}) + "</tr>")
    return (f"<table><thead><tr>{_cells_html(columns, set(), 'th')}</tr></thead>"
            f"<tbody>{''.join(body)}</tbody></table>")


def paper_table_html(paper: PaperTable) -> str:
    """HTML rendering of a published table; rows labelled like ours."""
    body = []
    for key, cells in paper.rows.items():
        label = paper.labels.get(key, tables.method_label(key))
        body.append("<tr>" + _cells_html((label, *cells), set()) + "</tr>")
    return (f"<table><thead><tr>{_cells_html(paper.columns, set(), 'th')}</tr></thead>"
            f"<tbody>{''.join(body)}</tbody></table>")


def _frame_html(frame: pd.DataFrame) -> str:
    return (f"<table><thead><tr>{_cells_html(frame.columns, set(), 'th')}</tr></thead><tbody>"
            + "".join("<tr>" + _cells_html(r, set()) + "</tr>" for r in frame.itertuples(index=False))
            + "</tbody></table>")


# --------------------------------------------------------------------------- inputs


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _find(run_dir: Path, relative: Path) -> Path | None:
    """``relative`` (Parquet) or the CSV beside it, whichever exists first."""
    for candidate in (run_dir / relative, (run_dir / relative).with_suffix(".csv")):
        if candidate.is_file():
            return candidate
    return None


def _read_frame(path: Path) -> pd.DataFrame:
    try:
        return pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path)
    except Exception as error:  # the reader's own message names the format problem
        raise ValueError(f"{path}: cannot be read as {path.suffix[1:]}: {error}") from error


def _trajectory_files(run_dir: Path) -> list[Path]:
    """Scene files (one scenario each) directly in the trajectory folder."""
    folder = run_dir / TRAJECTORY_DIR
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.suffix in (".json", ".npz") and p.is_file())


def _episode_trajectory_groups(run_dir: Path) -> dict[str, list[Path]]:
    """Closed-loop per-episode trajectories (<method>/seed<S>/<scenario>.npz) grouped by scenario."""
    groups: dict[str, list[Path]] = {}
    for path in sorted((run_dir / TRAJECTORY_DIR).glob("*/seed*/*.npz")):
        groups.setdefault(path.stem, []).append(path)
    return groups


def load_episode_trajectories(paths: list[Path]) -> dict:
    """Per-episode trajectory files of one scenario (closed-loop stage format), read by the benchmark's
    scene reader, -> a scene dict as :func:`load_trajectory` returns; labels are ``method`` (seed -1)
    or ``method/seedS``."""
    scene = read_scene({episode_label(path): path for path in paths})
    return {"scenario_id": scene.scenario_id, "goal": scene.goal, "start": None, "goal_radius": scene.goal_radius,
            "obstacles": [overview_obstacle(o) for o in scene.obstacles], "trajectories": scene.positions()}


def load_trajectory(path: Path) -> dict:
    """One trajectory-overview file (layout in the module docstring) -> dict with scenario_id,
    goal (3,), start (3,) or None, goal_radius (m), obstacles (list), trajectories {method: (T, 3)}."""
    if path.suffix == ".json":
        try:
            raw = json.loads(path.read_text())
        except json.JSONDecodeError as error:
            raise ValueError(f"{path}: invalid JSON: {error}") from error
        missing = [k for k in ("goal", "obstacles", "trajectories") if k not in raw]
        if missing:
            raise ValueError(f"{path}: missing key(s) {missing}")
        paths = {m: np.asarray(p, dtype=float) for m, p in raw["trajectories"].items()}
        return {"scenario_id": raw.get("scenario_id", path.stem), "goal": raw["goal"], "start": raw.get("start"),
                "goal_radius": float(raw.get("goal_radius", SUCCESS_RADIUS)), "obstacles": raw["obstacles"],
                "trajectories": paths}
    with np.load(path) as arrays:
        missing = [k for k in ("goal", "obstacles") if k not in arrays]
        if missing:
            raise ValueError(f"{path}: missing array(s) {missing}")
        paths = {k[len("traj_"):]: arrays[k] for k in arrays.files if k.startswith("traj_")}
        return {"scenario_id": path.stem, "goal": arrays["goal"],
                "start": arrays.get("start"),
                "goal_radius": float(arrays["goal_radius"]) if "goal_radius" in arrays else SUCCESS_RADIUS,
                "obstacles": [tuple(o) for o in arrays["obstacles"]], "trajectories": paths}


def _load_records(ctx: _Context, relative: Path, study: str) -> pd.DataFrame | None:
    path = _find(ctx.run_dir, relative)
    entry = {"input": f"{study} closed-loop records", "path": str(relative), "found": path is not None}
    ctx.inputs.append(entry)
    if path is None:
        return None
    frame = _read_frame(path)
    if "study" in frame.columns:
        frame = frame[frame["study"].astype(str) == study]
        if frame.empty:
            raise ValueError(f"{path}: no rows with study == {study!r}")
    records = stats.validate_records(frame, str(path))
    entry.update(path=str(path.relative_to(ctx.run_dir)), rows=len(records), sha256=_sha256(path))
    _note_design(ctx, records)
    return records


def _load_prediction(ctx: _Context) -> pd.DataFrame | None:
    path = _find(ctx.run_dir, PREDICTION_PATH)
    entry = {"input": "prediction metrics", "path": str(PREDICTION_PATH), "found": path is not None}
    ctx.inputs.append(entry)
    if path is None:
        return None
    metrics = tables.validate_prediction_metrics(_read_frame(path), str(path))
    entry.update(path=str(path.relative_to(ctx.run_dir)), rows=len(metrics), sha256=_sha256(path))
    return metrics


# --------------------------------------------------------------------------- sections


def _verdict_text(part: claims.ClaimPart) -> str:
    return f"not estimable ({tables.NOT_ESTIMABLE})" if part.verdict == claims.NOT_ESTIMABLE else part.verdict


def _agreement_html(effects: pd.DataFrame, published: dict[str, dict[str, tuple]]) -> str:
    """Per comparator and outcome the paper publishes: our estimate with its interval, the paper's
    value and the verdict, as :class:`claims.ClaimPart` computes them for the Claims section."""
    rows = [{"Comparator": tables.method_label(comparator), "Quantity": part.quantity,
             "This run": part.estimate_text, "Paper": part.paper_text, "Verdict": _verdict_text(part)}
            for comparator, part in claims.agreement_parts(effects, published)]
    if not rows:
        return ""
    return ('<div class="agreement"><h4>Does the reproduction reach the paper\'s conclusions?</h4>'
            + _frame_html(pd.DataFrame(rows)) + "</div>")


def _note_design(ctx: _Context, records: pd.DataFrame) -> None:
    """Remember whether a study has a cell with fewer than two episodes: its intervals print as n/e
    and the page explains that once (:func:`_not_estimable_note`)."""
    first = records[records["method"] == records["method"].iloc[0]]
    if any(not stats.interval_estimable(group["cell"]) for _, group in first.groupby("seed")):
        ctx.not_estimable = True


def _not_estimable_note() -> str:
    return (f'<p class="missing">{tables.NOT_ESTIMABLE} = not estimable. At least one factor cell holds fewer '
            f"than {stats.MIN_EPISODES_PER_CELL} replicates: resampling within such a cell has nothing to vary, "
            "so a bootstrap interval would collapse to the point estimate and claim a precision the design does "
            f"not have. Those intervals are left out ({tables.NOT_ESTIMABLE} in the tables, NaN in the CSV files). "
            "Use two or more replicates per cell for inference; the paper uses 5.</p>")


def _comparators(records: pd.DataFrame, order: tuple[str, ...]) -> list[str]:
    methods = stats.ordered_methods(records["method"].tolist(), order)
    return [m for m in methods if m != stats.BASE_METHOD]


def _closed_loop_section(ctx: _Context, records: pd.DataFrame | None) -> Section:
    section = Section("closed-loop", "Closed-loop benchmark (ensemble study)")
    if records is None:
        section.missing = f"{ENSEMBLE_PATH} not found: no closed-loop table, paired effects or figures."
        return section
    section.blocks.append(ctx.table(tables.closed_loop_table(records), PAPER_FIGURES["closed_loop"]))
    methods = set(records["method"])
    if stats.BASE_METHOD not in methods:
        section.blocks.append(f'<p class="missing">No {stats.BASE_METHOD} episodes: paired effects need the base '
                              f"method (present: {', '.join(sorted(methods))}).</p>")
        return section
    comparators = _comparators(records, tables.ENSEMBLE_ORDER)
    if not comparators:
        section.blocks.append('<p class="missing">Only the base method is present: no paired effects.</p>')
        return section
    effects = stats.paired_effects(records, stats.BASE_METHOD, comparators, n_draws=ctx.n_draws, random=ctx.seed)
    section.blocks.append(ctx.table(tables.paired_effects_table(effects), PAPER_FIGURES["paired_effects"],
                                    note=_agreement_html(effects, PAPER_PAIRED_EFFECTS)))
    summary = stats.stratified_summary(records, stats.BASE_METHOD, comparators, n_draws=ctx.n_draws,
                                       random=ctx.seed)
    section.blocks.append(ctx.table(tables.stratified_table(summary), PAPER_FIGURES["stratified"]))
    section.blocks.append(ctx.table(tables.stratified_effects_table(summary)))
    learned = [m for m in comparators if m not in NON_LEARNED]
    if learned:
        paired = stats.paired_outcomes(records, stats.BASE_METHOD, learned, "final_error")
        diffs = {m: paired.differences[i].ravel() for i, m in enumerate(learned)}
        section.blocks.append(ctx.figure(
            "paired_final_error_differences",
            f"Per-episode paired final-error differences, AquaJEPA-base minus each learned comparator "
            f"({paired.scenario_ids.size} episodes each; below zero favours base; boxes are interquartile ranges).",
            lambda stem: figures.plot_paired_differences(diffs, stem)))
    learned_all = stats.ordered_methods([stats.BASE_METHOD, *learned], tables.ENSEMBLE_ORDER)
    means = stats.level_means(records, learned_all, "jerlov", n_draws=ctx.n_draws, random=ctx.seed)
    section.blocks.append(ctx.figure(
        "final_error_by_visibility",
        "Mean final error per visibility coefficient for the learned methods, pooling layouts and regimes; "
        "error bars are paired-cell bootstrap 95% intervals.",
        lambda stem: figures.plot_level_means(means, stem)))
    all_methods = stats.ordered_methods(records["method"].tolist(), tables.ENSEMBLE_ORDER)
    section.blocks.append(ctx.figure(
        "success_by_layout_and_regime", "Success rate by layout and dynamics regime (counts on the bars).",
        lambda stem: figures.plot_success_by_layout_and_regime(records, all_methods, stem)))
    return section


def _seedwise_section(ctx: _Context, records: pd.DataFrame | None) -> Section:
    section = Section("seedwise", "Seed-wise AquaJEPA family analysis (single checkpoints)")
    if records is None:
        section.missing = f"{SEEDWISE_PATH} not found: no seed-wise family table or hierarchical effects."
        return section
    section.blocks.append(ctx.table(tables.seedwise_family_table(records), PAPER_FIGURES["seedwise_family"]))
    if stats.BASE_METHOD not in set(records["method"]):
        section.blocks.append(f'<p class="missing">No {stats.BASE_METHOD} episodes: no paired effects.</p>')
        return section
    comparators = _comparators(records, tables.SEEDWISE_FAMILY + tables.SEEDWISE_CONTROLS)
    if not comparators:
        return section
    effects = stats.paired_effects(records, stats.BASE_METHOD, comparators, n_draws=ctx.n_draws,
                                   random=ctx.seed, hierarchical=True)
    per_seed = stats.per_seed_estimates(records, stats.BASE_METHOD, comparators)
    section.blocks.append(ctx.table(tables.seedwise_effects_table(effects, per_seed),
                                    PAPER_FIGURES["seedwise_paired_effects"],
                                    note=_agreement_html(effects, PAPER_SEEDWISE_EFFECTS)))
    paired = stats.paired_outcomes(records, stats.BASE_METHOD, comparators, "final_error")
    seeds = np.repeat(paired.seeds, paired.scenario_ids.size)
    diffs = {m: paired.differences[i].ravel() for i, m in enumerate(comparators)}
    section.blocks.append(ctx.figure(
        "seedwise_paired_final_error_differences",
        f"Seed-wise per-episode paired final-error differences, AquaJEPA-base minus each comparator "
        f"({paired.seeds.size} seeds x {paired.scenario_ids.size} scenarios; dots coloured by training seed).",
        lambda stem: figures.plot_paired_differences(diffs, stem, hue={m: seeds for m in comparators})))
    return section


def _prediction_section(ctx: _Context, metrics: pd.DataFrame | None) -> Section:
    section = Section("prediction", "Held-out prediction and sensor interventions")
    if metrics is None:
        section.missing = f"{PREDICTION_PATH} (or .csv) not found: no prediction or sensor-intervention table."
        return section
    section.blocks.append(ctx.table(tables.prediction_table(metrics), PAPER_FIGURES["prediction"]))
    if metrics["method"].isin(tables.INTERVENTION_METHODS).any():
        section.blocks.append(ctx.table(tables.intervention_table(metrics), PAPER_FIGURES["sensor_interventions"]))
    else:
        section.blocks.append(f'<p class="missing">None of {", ".join(tables.INTERVENTION_METHODS)} is in the '
                              "prediction metrics: no sensor-intervention table.</p>")
    return section


def _trajectory_section(ctx: _Context) -> Section:
    section = Section("trajectories", "Trajectory overviews")
    sources: list[tuple[str, Callable[[], dict]]] = [
        (p.stem, lambda p=p: load_trajectory(p)) for p in _trajectory_files(ctx.run_dir)]
    sources += [(stem, lambda g=group: load_episode_trajectories(g))
                for stem, group in _episode_trajectory_groups(ctx.run_dir).items()]
    ctx.inputs.append({"input": "trajectory overviews", "path": str(TRAJECTORY_DIR), "found": bool(sources),
                       "rows": len(sources)})
    if not sources:
        section.missing = f"{TRAJECTORY_DIR}/ has no scene files or episode trajectories: no trajectory overviews."
        return section
    if len(sources) > MAX_TRAJECTORY_FIGURES:
        section.blocks.append(f'<p class="note">Showing the first {MAX_TRAJECTORY_FIGURES} of {len(sources)} '
                              "scenarios (sorted by file name).</p>")
    for index, (stem, load) in enumerate(sources[:MAX_TRAJECTORY_FIGURES]):
        scene = load()
        section.blocks.append(ctx.figure(
            f"trajectory_{index:02d}_{stem}"[:80],
            f"Trajectories in scenario {scene['scenario_id']} (top-down; dashed circle = 1 m success radius).",
            lambda stem, s=scene: figures.plot_trajectory_overview(
                s["trajectories"], s["obstacles"], s["goal"], stem, start=s["start"],
                goal_radius=s["goal_radius"], title=f"Scenario {s['scenario_id']}")))
    return section


def _claim_cell(text: str, note: str = "", css: str = "", span: int = 1, bold: bool = False) -> str:
    """One table cell: escaped ``text`` (bold if asked), a small ``note`` line under it."""
    attributes = (f' rowspan="{span}"' if span > 1 else "") + (f' class="{css}"' if css else "")
    body = f"<b>{html.escape(text)}</b>" if bold else html.escape(text)
    if note:
        body += f'<br><span class="note">{html.escape(note)}</span>'
    return f"<td{attributes}>{body}</td>"


def _claims_html(claim_list: list[claims.Claim]) -> str:
    """One row per part; the claim's key, statement and verdict span its parts."""
    rows = []
    for claim in claim_list:
        span = len(claim.parts)
        for index, part in enumerate(claim.parts):
            cells = [
                _claim_cell(part.quantity),
                _claim_cell(part.estimate_text, "; ".join(x for x in (part.detail, part.interval) if x)),
                _claim_cell(part.paper_text),
                _claim_cell(part.verdict, part.reason, _verdict_class(part.verdict)),
            ]
            if index == 0:
                cells.insert(0, f'<td rowspan="{span}" class="claim"><b>{claim.key}</b> '
                                f"{html.escape(claim.statement)}</td>")
                cells.append(_claim_cell(claim.verdict, css=_verdict_class(claim.verdict), span=span, bold=True))
            rows.append(f"<tr>{''.join(cells)}</tr>")
    header = _cells_html(("Claim", "Quantity", "This run [95% CI]", "Paper", "Part verdict", "Claim verdict"),
                         set(), "th")
    return f'<table class="claims"><thead><tr>{header}</tr></thead><tbody>{"".join(rows)}</tbody></table>'


def _verdict_class(verdict: str) -> str:
    return "verdict-" + verdict.replace(" ", "-")


def _claims_section(ctx: _Context, ensemble: pd.DataFrame | None, seedwise: pd.DataFrame | None,
                    metrics: pd.DataFrame | None) -> Section:
    """The paper's claims C1-C6 (:mod:`aquajepa.evaluation.claims`), first on the page."""
    section = Section("claims", "Claims: does this run reproduce the paper's conclusions?")
    claim_list = claims.evaluate_claims(ensemble, seedwise, metrics, n_draws=ctx.n_draws, random=ctx.seed)
    table = claims.claims_table(claim_list)
    tables.write_table(table, ctx.out_dir / "tables")
    counts = pd.Series([c.verdict for c in claim_list]).value_counts()
    tally = ", ".join(f"{int(counts[v])} {v}" for v in stats.CLAIM_VERDICTS if v in counts)
    links = " · ".join(f'<a href="tables/{table.name}.{ext}">{ext.upper()}</a>' for ext in ("csv", "md", "tex"))
    rule = ("Verdicts are computed from our estimate, its 95% interval and the sign of the paper's value, never "
            "typed: reproduced = same sign as the paper and the interval excludes zero; contradicted = opposite "
            "sign and the interval excludes zero; inconclusive = the interval includes or touches zero; not "
            "estimable = no interval (the reason is given). A claim with several parts is reproduced only if "
            "every part is, contradicted if any part is. Estimands and intervals: docs/evaluation.md, “Claims”.")
    method = (f"Closed-loop intervals are 95% percentile intervals from {ctx.n_draws:,} bootstrap draws (generator "
              f"seed {ctx.seed}): the ensemble study resamples whole paired episodes within each factor cell and "
              "averages cell means with equal weight; the seed-wise study resamples training seeds and the "
              "replicates within each cell. Frames and control steps are never resampled. Prediction-metric "
              "claims use a paired Student-t interval over training seeds. W/T/L counts lower/equal/higher "
              "final error (or higher/equal/lower success) for the first-named method (ties are exact).")
    section.blocks.append(f'<p class="tally">{html.escape(tally)} (of {len(claim_list)} claims).</p>'
                          f'<figure class="table" id="table-claims">{_claims_html(claim_list)}'
                          f'<p class="files">{links}</p></figure>'
                          f'<p class="note">{html.escape(rule)}</p><p class="note">{html.escape(method)}</p>')
    if ctx.not_estimable:
        section.blocks.append(_not_estimable_note())
    return section


def format_duration(seconds: float | None) -> str:
    """A duration as people read it: ``42.0 s``, ``9 min 48 s``, ``1 h 02 min``; an em dash when unknown."""
    if seconds is None or not np.isfinite(seconds) or seconds < 0:
        return tables.MISSING
    if seconds < 60:
        return f"{seconds:.1f} s"
    whole = int(round(seconds))
    if whole < 3600:
        return f"{whole // 60} min {whole % 60} s"
    return f"{whole // 3600} h {(whole % 3600) // 60:02d} min"


def format_timestamp(epoch: float | None) -> str:
    """Seconds since the epoch as an ISO 8601 UTC time, ``2026-12-15T06:20:20Z``; an em dash when unknown."""
    if not isinstance(epoch, int | float) or not np.isfinite(epoch):
        return tables.MISSING
    return datetime.fromtimestamp(float(epoch), UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def run_status(manifest: dict) -> str:
    """The run's status as the manifest records it, with its job counts. Inside a pipeline the report is
    the run's last job, so its copy of the manifest still says "running"; say what that means."""
    status = str(manifest.get("status", "not recorded"))
    jobs = manifest.get("jobs")
    jobs = jobs if isinstance(jobs, dict) else {}
    counts = pd.Series([str(j.get("status", "pending")) for j in jobs.values() if isinstance(j, dict)],
                       dtype=object).value_counts()
    tally = ", ".join(f"{int(n)} {state}" for state, n in counts.items())
    if status == "running" and jobs:
        others = [j for name, j in jobs.items() if isinstance(j, dict) and j.get("stage") != "report"]
        if others and all(j.get("status") in ("run", "cached") for j in others):
            return (f"running, report last: every job before the report finished ({tally}); the manifest "
                    "records the run's final status after this report")
        return f"running: an unfinished run ({tally})"
    return f"{status} ({tally})" if tally else status


def _run_facts(ctx: _Context, manifest: dict) -> pd.DataFrame:
    started, finished = manifest.get("started"), manifest.get("finished")
    wall = manifest.get("wall_s")
    if wall is None and isinstance(started, int | float):
        wall_text = f"{format_duration(datetime.now(UTC).timestamp() - started)} until this report"
    else:
        wall_text = format_duration(wall)
    command = manifest.get("command")
    facts = {
        "run directory": str(ctx.source_run_dir or ctx.run_dir),
        "preset": manifest.get("preset"), "status": run_status(manifest),
        "started (UTC)": format_timestamp(started), "finished (UTC)": format_timestamp(finished),
        "wall time": wall_text, "command": " ".join(map(str, command)) if isinstance(command, list) else command,
        "overrides": ", ".join(map(str, manifest.get("overrides") or [])) or None,
        "config hash": manifest.get("config_hash"), "code revision": manifest.get("code_revision"),
    }
    return pd.DataFrame([(k, v) for k, v in facts.items() if v not in (None, "")], columns=["run", "value"])


def _stage_timings(stages: dict) -> pd.DataFrame:
    rows = [{"stage": name, "jobs": t.get("jobs", ""), "run": t.get("run", ""), "cached": t.get("cached", ""),
             "failed": t.get("failed", ""), "wall time": format_duration(t.get("wall_s")),
             "task time (sum)": format_duration(t.get("task_s"))}
            for name, t in stages.items() if isinstance(t, dict)]
    return pd.DataFrame(rows)


def _read_manifest(ctx: _Context) -> dict | None:
    manifest_path = ctx.run_dir / MANIFEST_PATH
    ctx.inputs.append({"input": "manifest", "path": str(MANIFEST_PATH), "found": manifest_path.is_file()})
    if not manifest_path.is_file():
        return None
    try:
        manifest = json.loads(manifest_path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"{manifest_path}: invalid JSON: {error}") from error
    ctx.inputs[-1]["sha256"] = _sha256(manifest_path)
    return manifest if isinstance(manifest, dict) else {"manifest": manifest}


def _run_section(ctx: _Context, manifest: dict | None) -> Section:
    """Provenance, last on the page and folded: the run (directory, status, times), its stages, the
    report's inputs, then every manifest entry (configuration, versions, machine, jobs) folded again."""
    section = Section("run", "Run: provenance, configuration and versions")
    blocks = []
    if manifest is not None:
        facts = _run_facts(ctx, manifest)
        blocks.append(_frame_html(facts))
        if isinstance(manifest.get("stages"), dict) and manifest["stages"]:
            blocks.append("<h4>Stages</h4>" + _frame_html(_stage_timings(manifest["stages"])))
        summary = " · ".join(f"{k}: {v}" for k, v in facts.itertuples(index=False)
                             if k in ("preset", "status", "wall time"))
    else:
        blocks.append(f'<p class="missing">{MANIFEST_PATH} not found: the run\'s configuration and '
                      "versions are unknown.</p>")
        summary = f"{MANIFEST_PATH} not found"
    inputs = pd.DataFrame([{"input": i["input"], "path": i["path"], "status": "found" if i["found"] else "MISSING",
                            "rows/files": i.get("rows", ""), "sha256": i.get("sha256", "")[:16]}
                           for i in ctx.inputs])
    versions = pd.DataFrame(list(_generator_versions().items()), columns=["report generated with", "version"])
    blocks.append("<h4>Report inputs</h4>" + _frame_html(inputs) + _frame_html(versions))
    shown = {"preset", "status", "started", "finished", "wall_s", "command", "overrides", "config_hash",
             "code_revision", "stages"}
    rest = {k: v for k, v in (manifest or {}).items() if k not in shown}
    scalars = [(k, v) for k, v in rest.items() if not isinstance(v, dict | list)]
    if scalars:
        blocks.append(_frame_html(pd.DataFrame(scalars, columns=["manifest", "value"])))
    for key, value in rest.items():
        if isinstance(value, dict | list):  # config, versions, machine, jobs, ...: folded, no script needed
            text = html.escape(json.dumps(value, indent=2, sort_keys=True, default=str))
            blocks.append(f"<details><summary>{html.escape(key)}</summary><pre>{text}</pre></details>")
    section.blocks.append(f'<details class="provenance"><summary>{html.escape(summary)} (open for the run\'s '
                          f"directory, times, stages, inputs, configuration and versions)</summary>"
                          f"{''.join(blocks)}</details>")
    return section


def _generator_versions() -> dict[str, str]:
    import matplotlib

    from aquajepa import __version__

    return {"aquajepa": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "pandas": pd.__version__, "matplotlib": matplotlib.__version__, "platform": platform.platform()}


_CSS = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1400px;padding:0 1em;color:#222}
h1{font-size:1.6em} h2{border-bottom:2px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;font-size:.85em;margin:.3em 0}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:right} th{background:#f2f2f2}
td:first-child,th:first-child{text-align:left} tr.group td{background:#fafafa;font-style:italic;text-align:left}
.pair{display:flex;flex-wrap:wrap;gap:2em;align-items:flex-start}
.paper{background:#f7f9fc;padding:0 .8em;border-left:3px solid #8aa4d6}
figure{margin:1.2em 0} figcaption{font-size:.9em;color:#444;margin-bottom:.4em}
figure.plot img{max-width:100%;border:1px solid #eee}
.missing{background:#fff3f3;border-left:4px solid #d62728;padding:.5em .8em}
.note,.source,.files{font-size:.8em;color:#555} pre{background:#f6f6f6;padding:.6em;overflow:auto;font-size:.8em}
table.claims td,table.claims th{text-align:left;vertical-align:top} table.claims td.claim{max-width:24em}
.verdict-reproduced{background:#e8f5e9} .verdict-contradicted{background:#fdecea}
.verdict-inconclusive{background:#fff8e1} .verdict-not-estimable{background:#f2f2f2;color:#555}
details.provenance>summary{cursor:pointer;font-weight:600}
"""


def _page(ctx: _Context, sections: list[Section]) -> str:
    generated = format_timestamp(datetime.now(UTC).timestamp())
    toc = "".join(f'<li><a href="#{s.key}">{html.escape(s.title)}</a>{" (missing)" if s.missing else ""}</li>'
                  for s in sections)
    body = []
    for s in sections:
        content = f'<p class="missing">Section missing: {html.escape(s.missing)}</p>' if s.missing else "".join(s.blocks)
        body.append(f'<section id="{s.key}"><h2>{html.escape(s.title)}</h2>{content}</section>')
    run_dir = ctx.source_run_dir or ctx.run_dir
    return (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>AquaJEPA report: '
            f"{html.escape(run_dir.name)}</title><style>{_CSS}</style></head><body>"
            f"<h1>AquaJEPA reproduction report</h1><p>Run directory <code>{html.escape(str(run_dir))}</code>, "
            f"generated {generated}. Published numbers: {html.escape(PAPER_CITATION)}.</p>"
            f"<nav><h3>Contents</h3><ul>{toc}</ul></nav>{''.join(body)}</body></html>")


def _swap_in(built: Path, target: Path) -> None:
    """Replace ``target`` (a folder, or a symlink such as a pipeline view) by ``built`` so that
    readers never see a half-written report; a replaced symlink's target is left untouched."""
    old = None
    if target.is_symlink() or target.exists():
        old = Path(tempfile.mkdtemp(prefix=".report-old-", dir=target.parent))
        target.rename(old / "report")
    built.rename(target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def _build(ctx: _Context) -> None:
    """Every section into ``ctx.out_dir``; index.html is written last, atomically. The claims open the
    page, provenance closes it."""
    manifest = _read_manifest(ctx)
    metrics = _load_prediction(ctx)
    ensemble_records = _load_records(ctx, ENSEMBLE_PATH, "ensemble")
    seedwise_records = _load_records(ctx, SEEDWISE_PATH, "seedwise")
    claims_section = _claims_section(ctx, ensemble_records, seedwise_records, metrics)
    prediction = _prediction_section(ctx, metrics)
    ensemble = _closed_loop_section(ctx, ensemble_records)
    seedwise = _seedwise_section(ctx, seedwise_records)
    trajectories = _trajectory_section(ctx)
    run = _run_section(ctx, manifest)
    page = _page(ctx, [claims_section, prediction, ensemble, seedwise, calibration_section(ctx), trajectories, run])
    atomic_write_text(ctx.out_dir / "index.html", page)


def write_report(run_dir: str | Path, *, out_dir: str | Path | None = None, n_draws: int = 10_000,
                 seed: int = 0, source_run_dir: str | Path | None = None) -> Path:
    """Write the report of ``run_dir`` and return the path of its index.html.

    Default destination ``RUN_DIR/report/``, built in a temporary folder and swapped in whole.
    With ``out_dir`` (e.g. a pipeline job's work folder, whose publication the caller makes
    atomic) the files are written there in place, index.html last. ``n_draws`` bootstrap draws
    per interval, ``seed`` the bootstrap generator seed (same inputs and seed -> same numbers).
    ``source_run_dir`` is the run directory the page names when ``run_dir`` is a staging copy of it
    (the pipeline's report job); default ``run_dir``.
    Raises :class:`ReportInputError` when no result input exists and ``ValueError`` for malformed
    inputs or unpaired episodes (naming the file, method and scenario ids).
    """
    run_dir = Path(run_dir).resolve()
    source = Path(source_run_dir).resolve() if source_run_dir is not None else None
    if not run_dir.is_dir():
        raise ReportInputError(f"run directory {run_dir} does not exist")
    present = [p for p in (ENSEMBLE_PATH, SEEDWISE_PATH, PREDICTION_PATH) if _find(run_dir, p)]
    if not present and not _trajectory_files(run_dir) and not _episode_trajectory_groups(run_dir):
        raise ReportInputError(
            f"{run_dir}: no report inputs; expected at least one of {ENSEMBLE_PATH}, {SEEDWISE_PATH}, "
            f"{PREDICTION_PATH} (or .csv) or trajectories under {TRAJECTORY_DIR}/")
    if out_dir is not None:
        out_dir = Path(out_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
        _build(_Context(run_dir=run_dir, out_dir=out_dir, n_draws=n_draws, seed=seed, source_run_dir=source))
        return out_dir / "index.html"
    build = make_temporary_dir(run_dir, ".report-build-")  # the published report/: not mkdtemp's 0700
    try:
        _build(_Context(run_dir=run_dir, out_dir=build, n_draws=n_draws, seed=seed, source_run_dir=source))
        _swap_in(build, run_dir / REPORT_DIR)
    except BaseException:
        shutil.rmtree(build, ignore_errors=True)
        raise
    return run_dir / REPORT_DIR / "index.html"
