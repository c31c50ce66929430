"""Batched, paired, resumable closed-loop studies (SPEC section 7).

Every controller of a study drives the same factorial scenarios; all pending scenarios of one
controller run in one lockstep batch (:func:`aquajepa.control.rollout.run_episodes`), so model
inference is batched across episodes. Pairing is structural: a scenario fully defines its world
(map, pose, current, lighting, dynamics, DVL schedule) and every controller gets the same list.
Results are stored per episode (:mod:`aquajepa.benchmark.shards`), so a killed study resumes.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from aquajepa.atomic import atomic_write, atomic_write_json
from aquajepa.benchmark.plan import plan_batches, scenario_factors
from aquajepa.benchmark.shards import ShardStore, controller_fingerprint
from aquajepa.benchmark.studies import NON_LEARNED, ControllerSpec, controller_keys, study_controllers
from aquajepa.benchmark.trace import TRACE_MANIFEST, trace_store, traced
from aquajepa.benchmark.workers import build_controller, run_and_store_batch, run_plan_in_workers
from aquajepa.control.rollout import load_checked_model
from aquajepa.facts import CONTROL_DT, TRAINING_SEEDS
from aquajepa.progress import count_bar

DEFAULT_IMAGE_SIZE = (96, 128)  # (H, W) rendered when the models do not say (e.g. reactive only)
STUDY_MANIFEST = "study.json"
CONTROLLER_BACKENDS = ("torch", "onnx")
ONNX_DIR = "onnx"  # out_dir/onnx/<method>/seed<S>: the onnx backend's exports


def _check_manifest(out_dir: Path, manifest: dict[str, Any], name: str = STUDY_MANIFEST,
                    option: str = "--out") -> None:
    path = out_dir / name
    if path.is_file():
        existing = json.loads(path.read_text())
        if existing != manifest:
            raise ValueError(f"{out_dir} holds a different run ({existing}); asked for {manifest}. "
                             f"Use another {option} directory.")


def export_for_study(spec: ControllerSpec, out_dir: Path, sensors) -> ControllerSpec:
    """``spec`` running on its ONNX export in ``out_dir/onnx/<method>/seed<S>`` (exported now unless an
    export of the same checkpoint files, sensor sizes and execution is already there)."""
    from aquajepa.control.export import CHECKPOINT_FILES, export_planner
    from aquajepa.deploy.manifest import DeployError, read_manifest, sha256_file

    if spec.method in NON_LEARNED:
        return spec
    folder = out_dir / ONNX_DIR / spec.method / f"seed{spec.seed}"
    camera, sonar = (sensors.image_height, sensors.image_width), (sensors.sonar_beams, sensors.sonar_bins)
    try:
        manifest = read_manifest(folder)
        current = [{n: sha256_file(c / n) for n in CHECKPOINT_FILES} for c in spec.checkpoints]
        reusable = ([m["checkpoint_sha256"] for m in manifest["members"]] == current
                    and manifest["camera_size"] == camera and manifest["sonar_size"] == sonar
                    and manifest["execution"] == spec.execution)
    except DeployError:
        reusable = False
    if not reusable:
        export_planner(spec.checkpoints, folder, method=spec.method, camera_size=camera, sonar_size=sonar,
                       execution=spec.execution)
    return replace(spec, onnx_dir=folder)


def run_study(models_dir: str | Path | None, study: str, out_dir: str | Path, replicates: int = 5,
              image_size: tuple[int, int] | None = None, scenarios: Sequence | None = None,
              methods: Sequence[str] | None = None, seeds: Sequence[int] = TRAINING_SEEDS,
              batch_size: int | None = None, progress: bool = True, torch_threads: int | None = None,
              workers: int = 1, execution: str = "sequence", trace_dir: str | Path | None = None,
              controller_backend: str = "torch"):
    """Run (or resume) a closed-loop study and return its episode table (pandas DataFrame).

    Args:
        models_dir: directory with ``<method>/seed<S>/`` checkpoint dirs (None when no controller of
            the run is learned, e.g. the calibration study).
        study: ``"ensemble"`` (3-seed ensembles, seed -1), ``"seedwise"`` (one checkpoint per seed)
            or ``"calibration"`` (the diagnostic controllers blind, reactive and oracle, seed -1;
            docs/benchmark-calibration.md).
        out_dir: results directory (layout in :mod:`aquajepa.benchmark.shards`).
        replicates: replicates of the 24-cell factorial design (ignored if ``scenarios`` is given).
        image_size: (H, W) rendered by the simulator; default the models' size, or 96x128.
        scenarios: override the factorial scenarios (factorial ids required), e.g. shortened ones.
        methods: run only these controllers of the study.
        seeds: training seeds (default 11, 22, 33).
        batch_size: environments per lockstep batch (default: all scenarios; the oracle's at most
            ``studies.BATCH_LIMITS``); batches are fixed chunks of ``scenarios`` and the unit of
            recomputation on resume.
        progress: show a rich progress bar.
        torch_threads: ``torch.set_num_threads`` for inference (default: leave as is; 1 per worker
            process when ``workers > 1``).
        workers: processes running (controller, batch) units in parallel (spawned, each with its own
            simulator and models). A unit's rows do not depend on which process ran it, so the
            results equal a serial run with the same ``batch_size`` and torch threads per process.
        execution: how every planner runs its chosen candidate until the next replan:
            ``"sequence"`` (its K commands, the default) or ``"first"`` (the paper's text: its first
            command held); docs/planner.md "What runs between replans". Part of ``study.json``,
            so a resume never mixes the two.
        trace_dir: also write every planner's per-replan trace, one Parquet per episode
            (:mod:`aquajepa.benchmark.trace`; ``trace.json`` there holds what ``study.json`` holds).
            An episode counts as done only with its trace, so a finished study given a trace
            directory reruns its planners' batches (rows unchanged, shards not rewritten) to trace them.
        controller_backend: ``"torch"`` (the planner in PyTorch, the default) or ``"onnx"``: each
            learned controller is exported (``control.export``) to ``out_dir/onnx/<method>/seed<S>``
            (reused while its checkpoints, sensor sizes and execution are unchanged) and runs on
            ``aquajepa.deploy.OnnxPlanner``; recorded in ``study.json`` (docs/deploy.md).

    Bad input (unknown study or method, missing models dir/checkpoints, a checkpoint that cannot
    drive the planner, a conflicting ``out_dir`` or ``trace_dir``) raises ValueError before anything
    is written.
    """
    import torch

    from aquajepa.control.candidates import PrimitiveBasis
    from aquajepa.control.planner import EXECUTIONS
    from aquajepa.sim import SensorConfig, factorial_scenarios

    if execution not in EXECUTIONS:
        raise ValueError(f"execution must be one of {', '.join(EXECUTIONS)}, got {execution!r}")
    if controller_backend not in CONTROLLER_BACKENDS:
        raise ValueError(f"controller backend must be one of {', '.join(CONTROLLER_BACKENDS)}, "
                         f"got {controller_backend!r}")
    if controller_backend == "onnx":
        from aquajepa.control.export import check_deploy_packages

        check_deploy_packages()
    specs = [replace(spec, execution=execution) for spec in study_controllers(models_dir, study, seeds, methods)]
    if batch_size is not None and batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    if int(workers) < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    scenarios = list(scenarios) if scenarios is not None else factorial_scenarios(replicates)
    if not scenarios:
        raise ValueError("no scenarios to run")
    ids = [s.scenario_id for s in scenarios]
    if len(set(ids)) != len(ids):
        raise ValueError("scenario ids must be unique")
    factors = {s.scenario_id: scenario_factors(s) for s in scenarios}
    if torch_threads is not None:
        torch.set_num_threads(int(torch_threads))
    models = {c: load_checked_model(c, s.method) for s in specs for c in s.checkpoints}
    sizes = {tuple(m.image_size) for m in models.values()}
    if image_size is None:
        image_size = sizes.pop() if len(sizes) == 1 else DEFAULT_IMAGE_SIZE
    image_size = (int(image_size[0]), int(image_size[1]))
    out_dir = Path(out_dir)
    manifest = {"study": study, "image_size": list(image_size), "scenario_ids": ids, "execution": execution}
    if controller_backend != "torch":  # absent for torch: studies written before the option resume as they were
        manifest["controller_backend"] = controller_backend
    _check_manifest(out_dir, manifest)
    store = ShardStore(out_dir)
    fingerprints = {spec: controller_fingerprint(spec) for spec in specs}
    for spec, fingerprint in fingerprints.items():
        store.check_controller(spec, fingerprint)
    trace_path = Path(trace_dir) if trace_dir is not None else None
    traces = None
    if trace_path is not None:
        _check_manifest(trace_path, manifest, TRACE_MANIFEST, "--trace")
        traces = trace_store(trace_path)
        for spec, fingerprint in fingerprints.items():
            if traced(spec):
                traces.check_controller(spec, fingerprint)
    sensors = SensorConfig(image_height=image_size[0], image_width=image_size[1])
    basis = PrimitiveBasis.from_allocation()
    out_dir.mkdir(parents=True, exist_ok=True)
    if controller_backend == "onnx":
        specs = [export_for_study(spec, out_dir, sensors) for spec in specs]
    atomic_write_json(out_dir / STUDY_MANIFEST, manifest, indent=1)
    for spec, fingerprint in fingerprints.items():
        store.write_controller(spec, fingerprint)
    if traces is not None:
        atomic_write_json(traces.root / TRACE_MANIFEST, manifest, indent=1)
        for spec, fingerprint in fingerprints.items():
            if traced(spec):
                traces.write_controller(spec, fingerprint)

    def is_done(spec: ControllerSpec, scenario_id: str) -> bool:
        return store.is_done(spec, scenario_id) and (
            traces is None or not traced(spec) or traces.is_done(spec, scenario_id))

    # Only missing shards are written; see plan_batches for why a chunk is rerun whole.
    plan = plan_batches(specs, scenarios, batch_size, is_done)
    total = sum(int(round(batch[0].duration / CONTROL_DT)) for _, batch in plan)
    with count_bar("{task.description}", enabled=progress) as bar:
        task = bar.add_task(f"{study} study", total=max(total, 1))
        if int(workers) > 1 and len(plan) > 1:
            run_plan_in_workers(plan, int(workers), torch_threads, study, factors, sensors, out_dir,
                                lambda steps: bar.advance(task, steps), trace_path)
        else:
            for spec, batch in plan:
                bar.update(task, description=f"{study}: {spec.label} x {len(batch)}")
                controller = build_controller(spec, models, basis, trace=traces is not None)
                run_and_store_batch(controller, spec, batch, sensors, store, study, factors,
                                    on_step=lambda: bar.advance(task), traces=traces)
    table = store.rows([ControllerSpec(m, s) for m, s in controller_keys(study, seeds)], ids)
    atomic_write(out_dir / "episodes.parquet", lambda tmp: table.to_parquet(tmp, index=False))
    return table
