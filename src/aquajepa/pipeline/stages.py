"""The reproduce graph: which jobs a preset makes, and thin adapters to each stage's Python API.

Graph (one job per box; arrows are artifact inputs)::

    collect -> train/<method>/seed<S> -> prediction/<method> -> prediction/all ---------------> report
                                      -> closed_loop/<study>/<controller>[/seed<S>][/shard<i>of<n>]
                                             -> closed_loop/<study> (merged table) -----------> report
    closed_loop/calibration/<controller>[/shard<i>of<n>] (no training) -> closed_loop/calibration -> report

Every adapter has the signature ``fn(task: TaskContext) -> dict | None`` and writes only under
``task.out_dir``. The functions actually used are looked up by stage name in a mapping (default
:data:`STAGE_FUNCTIONS`), so tests can run the same graph with small fake stages.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from aquajepa.benchmark.studies import NON_LEARNED
from aquajepa.facts import TRAINING_SEEDS
from aquajepa.pipeline.config import Preset, Resources
from aquajepa.pipeline.graph import Job, TaskContext, source_fingerprint
from aquajepa.pipeline.graph import Resources as JobResources

# File names inside artifacts (fake stages in tests write the same ones).
STORE_DIR = "store"  # the Zarr episode store inside the collect artifact
PREDICTION_TABLE = "metrics.parquet"
RECORDS_TABLE = "records.parquet"  # per-episode closed-loop rows of one shard
# The closed-loop studies a preset can enable (closed_loop.<study>), each merged into
# closed_loop/<study>.parquet; calibration holds the diagnostic controllers (report section of its own).
CLOSED_LOOP_STUDIES = ("ensemble", "seedwise", "calibration")

STAGE_FUNCTIONS: dict[str, str] = {
    "collect": "aquajepa.pipeline.stages:collect",
    "train": "aquajepa.pipeline.stages:train",
    "prediction": "aquajepa.pipeline.stages:predict",
    "closed_loop": "aquajepa.pipeline.stages:closed_loop",
    "report": "aquajepa.pipeline.stages:report",
}
MERGE_FUNCTION = "aquajepa.pipeline.stages:merge_tables"
MERGE_CLOSED_LOOP_FUNCTION = "aquajepa.pipeline.stages:merge_closed_loop"
TRAJECTORY_DIR = "trajectories"  # overview files inside the merged ensemble artifact
STUDY_DIR = "study"  # run_study's output folder inside a closed-loop shard artifact
MERGE_RESOURCES = JobResources(cpus=1.0, gpus=0.0)

# The aquajepa code (stage folders and single modules, relative to the package) that decides each
# stage's output: part of the artifact key. Each stage names the stages it is built from
# (docs/architecture.md: imports go one way), so editing the simulator re-collects and re-runs
# the closed loop, editing the benchmark re-runs the closed loop, and editing the report re-makes
# only the report. The bottom modules the stages run on are below every stage (not the commands'
# option parsing and error lines: parsing.py, cli_errors.py).
BOTTOM_CODE = ("facts.py", "atomic.py", "progress.py")
STAGE_CODE: dict[str, tuple[str, ...]] = {
    "collect": (*BOTTOM_CODE, "sim", "data"),
    "train": (*BOTTOM_CODE, "data", "models", "train"),
    "prediction": (*BOTTOM_CODE, "data", "models", "train", "evaluation/prediction.py"),
    "closed_loop": (*BOTTOM_CODE, "sim", "data", "models", "train", "control", "benchmark"),
    "report": (*BOTTOM_CODE, "benchmark", "evaluation"),
}


def stage_code_fingerprints(stage_code: Mapping[str, tuple[str, ...]] = STAGE_CODE) -> dict[str, str]:
    """Source fingerprint per stage (see :data:`STAGE_CODE`)."""
    package = Path(__file__).resolve().parents[1]
    return {stage: source_fingerprint(package / sub for sub in subs if (package / sub).exists())
            for stage, subs in stage_code.items()}


def _resources(cfg: Resources) -> JobResources:
    return JobResources(cpus=cfg.cpus, gpus=cfg.gpus)


def train_job_name(method: str, seed: int) -> str:
    return f"train/{method}/seed{seed}"


def model_view(method: str, seed: int) -> str:
    """Where a checkpoint appears in the run directory (the closed loop's ``models/<method>/seed<S>``)."""
    return f"models/{method}/seed{seed}"


def build_jobs(preset: Preset, functions: Mapping[str, str] | None = None) -> list[Job]:
    """The jobs of a whole ``reproduce`` run for ``preset``; ``functions`` maps stage -> ``module:function``."""
    fns = {**STAGE_FUNCTIONS, **(functions or {})}
    # The fingerprints describe the default adapters' code; a replaced stage function has its own.
    code = {stage: fingerprint if fns[stage] == STAGE_FUNCTIONS[stage] else ""
            for stage, fingerprint in stage_code_fingerprints().items()}
    data, train, closed = preset.data, preset.train, preset.closed_loop
    image_size = list(data.image_size)
    jobs = [Job(name="collect", stage="collect", func=fns["collect"],
                params={"episodes": data.episodes, "duration": data.duration, "image_size": image_size,
                        "seed": data.seed},
                resources=_resources(data.resources), views={"data": "."}, resumable=True, code=code["collect"],
                priority=4)]  # everything waits for the data: it starts before the reactive controller

    for method in train.methods:
        for seed in train.seeds:
            jobs.append(Job(
                name=train_job_name(method, seed), stage="train", func=fns["train"],
                params={"method": method, "seed": seed, "epochs": train.epochs, "batch_size": train.batch_size,
                        "learning_rate": train.learning_rate, "weight_decay": train.weight_decay,
                        "horizon": train.horizon, "image_size": image_size},
                deps={"data": "collect"}, resources=_resources(train.resources),
                views={model_view(method, seed): "."}, resumable=True, code=code["train"], priority=3))

    report_deps: dict[str, str] = {}
    if preset.prediction.enabled:
        methods = preset.prediction.methods or train.methods
        for method in methods:
            jobs.append(Job(
                name=f"prediction/{method}", stage="prediction", func=fns["prediction"],
                params={"method": method, "seeds": list(train.seeds), "image_size": image_size,
                        "horizon": train.horizon},
                deps={"data": "collect", **{f"seed{s}": train_job_name(method, s) for s in train.seeds}},
                resources=_resources(preset.prediction.resources), code=code["prediction"]))
        jobs.append(_merge_job("prediction/all", "prediction", [f"prediction/{m}" for m in methods],
                               PREDICTION_TABLE, PREDICTION_TABLE, {"prediction": "."}))
        report_deps["prediction"] = "prediction/all"

    for study in CLOSED_LOOP_STUDIES:
        cfg = getattr(closed, study)
        if not cfg.enabled:
            continue
        shard_names = []
        for controller in cfg.controllers:
            if controller in NON_LEARNED:  # no checkpoints, no training seeds
                groups: list[list[int]] = [[]]
            elif study == "ensemble":
                groups = [list(cfg.seeds)]  # one three-member ensemble per controller
            else:
                groups = [[s] for s in cfg.seeds]  # one checkpoint per training seed
            for seeds in groups:
                for shard in range(closed.scenario_shards):
                    name = f"closed_loop/{study}/{controller}"
                    if study == "seedwise" and seeds:
                        name += f"/seed{seeds[0]}"
                    if closed.scenario_shards > 1:
                        name += f"/shard{shard}of{closed.scenario_shards}"
                    jobs.append(Job(
                        name=name, stage="closed_loop", func=fns["closed_loop"],
                        params={"study": study, "controller": controller, "seeds": seeds,
                                "replicates": closed.replicates, "duration": closed.duration,
                                "layouts": list(closed.layouts), "jerlov": list(closed.jerlov),
                                "regimes": list(closed.regimes), "shard": shard,
                                "shards": closed.scenario_shards, "image_size": image_size,
                                "execution": closed.execution},
                        deps={f"{controller}/seed{s}": train_job_name(controller, s) for s in seeds},
                        resources=_resources(closed.resources), resumable=True, code=code["closed_loop"],
                        # The learned controllers are the longest jobs after training; the
                        # non-learned ones need no training and fill idle workers meanwhile.
                        priority=1 if controller in NON_LEARNED else 2))
                    shard_names.append(name)
        table = f"{study}.parquet"
        views = {f"closed_loop/{table}": table}
        if study == "ensemble":  # every controller's path per scenario: the report's overview figures
            views["closed_loop/trajectories"] = TRAJECTORY_DIR
        # The calibration study's paths are not the paper's trajectory pictures: a plain merge.
        jobs.append(_merge_job(f"closed_loop/{study}", "closed_loop", shard_names, RECORDS_TABLE, table, views,
                               func=MERGE_FUNCTION if study == "calibration" else MERGE_CLOSED_LOOP_FUNCTION))
        report_deps[study] = f"closed_loop/{study}"

    if preset.report.enabled:
        jobs.append(Job(name="report", stage="report", func=fns["report"],
                        params={"bootstrap_draws": preset.report.bootstrap_draws,
                                "bootstrap_seed": preset.report.bootstrap_seed}, deps=report_deps,
                        resources=_resources(preset.report.resources), views={"report": "."},
                        code=code["report"]))
    return jobs


def _merge_job(name: str, stage: str, parts: list[str], table: str, output: str,
               views: dict[str, str], func: str = MERGE_FUNCTION) -> Job:
    # Roles are zero-padded positions so the merged row order is the (deterministic) job order.
    return Job(name=name, stage=stage, func=func, params={"table": table, "output": output},
               deps={f"part{i:04d}": part for i, part in enumerate(parts)}, resources=MERGE_RESOURCES,
               views=views)


# --------------------------------------------------------------------------------------------
# Framework stage: concatenation of per-task tables


def merge_tables(task: TaskContext) -> dict[str, Any]:
    """Concatenate ``params.table`` from every input artifact (in role order) into ``params.output``."""
    import pandas as pd

    frames = [pd.read_parquet(task.inputs[role] / task.params["table"]) for role in sorted(task.inputs)]
    merged = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    merged.to_parquet(task.out_dir / task.params["output"], index=False)
    return {"rows": len(merged), "parts": len(frames)}


def merge_closed_loop(task: TaskContext) -> dict[str, Any]:
    """Merge a study's shard tables and write trajectory overviews (one scenario per file) beside them."""
    from aquajepa.benchmark.scenes import write_trajectory_overviews
    from aquajepa.benchmark.shards import SHARDS_DIR

    summary = merge_tables(task)
    shard_roots = [task.inputs[role] / STUDY_DIR / SHARDS_DIR for role in sorted(task.inputs)]
    written = write_trajectory_overviews([r for r in shard_roots if r.is_dir()], task.out_dir / TRAJECTORY_DIR)
    return {**summary, "trajectory_overviews": written}


# --------------------------------------------------------------------------------------------
# Adapters to the real stages


def _device(task: TaskContext) -> str:
    """``cuda`` when the task was granted a GPU and one is visible, else ``cpu``."""
    if task.gpus > 0:
        import torch

        if torch.cuda.is_available():
            return "cuda"
    return "cpu"


def _threads(task: TaskContext) -> int:
    return max(1, int(task.cpus))


def collect(task: TaskContext) -> dict[str, Any]:
    """Collect ``episodes`` training episodes of ``duration`` s at ``image_size`` into ``out_dir/store``,
    one simulator process per granted CPU. Fails (publishing nothing) if an episode is rejected
    every time; the rerun retries only the missing episodes."""
    from aquajepa.data.collect import CollectConfig
    from aquajepa.data.collect import collect as collect_dataset

    p = task.params
    config = CollectConfig(episodes=p["episodes"], duration=p["duration"], image_size=tuple(p["image_size"]),
                           seed=p["seed"])
    summary = collect_dataset(config, task.out_dir / STORE_DIR, workers=_threads(task), progress=False)
    if summary["failed"]:
        reasons = "; ".join(r["reason"] for r in summary["rejections"][-3:])
        raise RuntimeError(f"collect: episode(s) {', '.join(summary['failed_ids'])} rejected on every attempt "
                           f"({reasons})")
    return {k: summary[k] for k in ("planned", "written", "skipped", "seconds")}


def _window_dataset(task: TaskContext, split: str):
    from aquajepa.data.windows import WindowDataset

    p = task.params
    return WindowDataset(task.inputs["data"] / STORE_DIR, split, image_size=tuple(p["image_size"]),
                         horizon=p["horizon"])


def train(task: TaskContext) -> dict[str, Any]:
    """Train one method with one seed; the checkpoint directory is the artifact (resumes after a kill)."""
    from aquajepa.train.config import TrainConfig
    from aquajepa.train.trainer import train_method

    p = task.params
    recipe = TrainConfig(epochs=p["epochs"], batch_size=p["batch_size"], learning_rate=p["learning_rate"],
                         weight_decay=p["weight_decay"])
    train_method(p["method"], p["seed"], _window_dataset(task, "train"), _window_dataset(task, "val"),
                 task.out_dir, recipe, device=_device(task), progress=False, num_threads=_threads(task))
    metrics = json.loads((task.out_dir / "metrics.json").read_text())
    return {"method": p["method"], "seed": p["seed"], "metrics": {k: v for k, v in metrics.items()
                                                                   if isinstance(v, int | float | str)}}


def predict(task: TaskContext) -> dict[str, Any]:
    """Held-out prediction metrics of one method's checkpoints (every seed, every sensor intervention)."""
    import torch

    from aquajepa.evaluation.prediction import evaluate_prediction

    torch.set_num_threads(_threads(task))
    seeds = task.params["seeds"]
    frame = evaluate_prediction([task.inputs[f"seed{s}"] for s in seeds], _window_dataset(task, "test"),
                                device=_device(task))
    frame.to_parquet(task.out_dir / PREDICTION_TABLE, index=False)
    return {"rows": len(frame)}


def link_models(task: TaskContext, models_dir: Path) -> Path:
    """Lay out this task's checkpoints as ``models_dir/<method>/seed<S>`` (symlinks into artifacts)."""
    models_dir.mkdir(parents=True, exist_ok=True)
    for role, path in task.inputs.items():
        method, seed_part = role.split("/")
        link = models_dir / method / seed_part
        link.parent.mkdir(parents=True, exist_ok=True)
        if not link.is_symlink():
            os.symlink(path, link)
    return models_dir


def select_scenarios(params: Mapping[str, Any]) -> list:
    """This shard's factorial scenarios (:func:`aquajepa.benchmark.plan.select_scenarios` of the job's params)."""
    from aquajepa.benchmark.plan import select_scenarios as select

    return select(params["replicates"], params["layouts"], params["jerlov"], params["regimes"], params["duration"],
                  params["shard"], params["shards"])


def closed_loop(task: TaskContext) -> dict[str, Any]:
    """One shard of one controller of a closed-loop study -> ``records.parquet`` (one row per episode);
    resumable per scenario (the benchmark's own shards live in ``study/``)."""
    from aquajepa.benchmark.runner import run_study

    p = task.params
    frame = run_study(link_models(task, task.out_dir / "models"), p["study"], task.out_dir / STUDY_DIR,
                      image_size=tuple(p["image_size"]), scenarios=select_scenarios(p),
                      methods=[p["controller"]], seeds=p["seeds"] or TRAINING_SEEDS, progress=False,
                      torch_threads=_threads(task), execution=p["execution"])
    frame.to_parquet(task.out_dir / RECORDS_TABLE, index=False)
    return {"rows": len(frame)}


def report(task: TaskContext) -> dict[str, Any]:
    """The HTML report, built from this job's inputs and the run's manifest in a staging copy of the
    run directory (so the report writes only inside this artifact)."""
    import shutil

    from aquajepa.evaluation.report import write_report

    stage = task.out_dir / ".stage" / task.run_dir.name
    if stage.exists():
        shutil.rmtree(stage)
    (stage / "closed_loop").mkdir(parents=True)
    shutil.copyfile(task.run_dir / "manifest.json", stage / "manifest.json")
    if "prediction" in task.inputs:
        os.symlink(task.inputs["prediction"], stage / "prediction")
    for study in CLOSED_LOOP_STUDIES:
        if study in task.inputs:
            os.symlink(task.inputs[study] / f"{study}.parquet", stage / "closed_loop" / f"{study}.parquet")
    if "ensemble" in task.inputs and (task.inputs["ensemble"] / TRAJECTORY_DIR).is_dir():
        os.symlink(task.inputs["ensemble"] / TRAJECTORY_DIR, stage / "closed_loop" / "trajectories")
    index = write_report(stage, n_draws=task.params["bootstrap_draws"], seed=task.params["bootstrap_seed"],
                         source_run_dir=task.run_dir)
    for entry in (stage / "report").iterdir():
        os.replace(entry, task.out_dir / entry.name)
    shutil.rmtree(task.out_dir / ".stage")
    return {"index": Path(index).name}
