"""Small deterministic stand-ins for the real stages, with the real adapters' signature and file names.

They make the pipeline machinery testable on its own: outputs depend only on params and inputs
(seeded), ``FAKE_STAGE_DELAY`` (s per step) slows them so a test can kill the run mid-stage, and
each step records the worker pid in the work directory so a test can check workers died too.
Train and closed loop are resumable in their work directory, as the real ones are.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

import numpy as np
import pandas as pd

from aquajepa.atomic import atomic_write_text
from aquajepa.pipeline.graph import TaskContext
from aquajepa.pipeline.stages import PREDICTION_TABLE, RECORDS_TABLE, STORE_DIR

MODULE = "pipeline_fake_stages"
FUNCTIONS = {stage: f"{MODULE}:{stage}" for stage in ("collect", "train", "prediction", "closed_loop", "report")}


def _step(task: TaskContext) -> None:
    with open(task.out_dir / "pids.txt", "a") as handle:
        handle.write(f"{os.getpid()}\n")
    time.sleep(float(os.environ.get("FAKE_STAGE_DELAY", "0")))


def _seed_of(*parts: object) -> int:
    return int.from_bytes(hashlib.sha256(repr(parts).encode()).digest()[:8], "little")


def collect(task: TaskContext) -> dict:
    p = task.params
    _step(task)
    rng = np.random.default_rng(p["seed"])
    frames = rng.normal(size=(p["episodes"], int(p["duration"] * 10), *p["image_size"])).astype(np.float32)
    store = task.out_dir / STORE_DIR
    store.mkdir(exist_ok=True)
    np.save(store / "frames.npy", frames)
    return {"episodes": p["episodes"]}


def train(task: TaskContext) -> dict:
    p = task.params
    frames = np.load(task.inputs["data"] / STORE_DIR / "frames.npy")
    weights = np.random.default_rng(_seed_of(p["method"], p["seed"])).normal(size=frames.shape[-1])
    for epoch in range(p["epochs"]):
        state = task.out_dir / f"epoch{epoch}.npy"
        if state.exists():  # resume after a kill, like the real trainer
            weights = np.load(state)
            continue
        _step(task)
        weights = 0.9 * weights + 0.1 * frames.mean(axis=(0, 1, 2)) + 0.01 * p["learning_rate"]
        tmp = task.out_dir / f".epoch{epoch}.tmp.npy"
        np.save(tmp, weights)
        os.replace(tmp, state)
    np.save(task.out_dir / "model.npy", weights)
    atomic_write_text(task.out_dir / "config.json", json.dumps({"method": p["method"], "seed": p["seed"]}))
    return {"method": p["method"], "seed": p["seed"]}


def prediction(task: TaskContext) -> dict:
    p = task.params
    _step(task)
    rows = []
    for seed in p["seeds"]:
        weights = np.load(task.inputs[f"seed{seed}"] / "model.npy")
        for condition in ("nominal", "camera_absent"):
            rows.append({"method": p["method"], "seed": seed, "condition": condition,
                         "velocity_mae": float(np.abs(weights).mean()) + (condition != "nominal") * 0.01})
    pd.DataFrame(rows).to_parquet(task.out_dir / PREDICTION_TABLE, index=False)
    return {"rows": len(rows)}


def scenario_ids(p: dict) -> list[str]:
    ids = [f"{layout}/j{jerlov:.2f}/{regime}/r{r}" for layout in p["layouts"] for jerlov in p["jerlov"]
           for regime in p["regimes"] for r in range(p["replicates"])]
    return ids[p["shard"]::p["shards"]]


def closed_loop(task: TaskContext) -> dict:
    p = task.params
    skill = sum(float(np.load(path / "model.npy").mean()) for path in task.inputs.values())
    rows_dir = task.out_dir / "rows"
    rows_dir.mkdir(exist_ok=True)
    for index, scenario in enumerate(scenario_ids(p)):
        row_path = rows_dir / f"{index:05d}.json"
        if row_path.exists():  # resumable per scenario, as the real benchmark is
            continue
        _step(task)
        rng = np.random.default_rng(_seed_of(scenario, p["controller"], tuple(p["seeds"])))
        final_error = abs(float(rng.normal(1.0, 0.3)) - 0.1 * skill)
        row = {"study": p["study"], "method": p["controller"],
               "seed": p["seeds"][0] if p["study"] == "seedwise" and p["seeds"] else -1,
               "scenario_id": scenario, "final_error": final_error, "success": final_error <= 1.0,
               "wall_time": time.perf_counter()}
        atomic_write_text(row_path, json.dumps(row))
    frame = pd.DataFrame([json.loads(f.read_text()) for f in sorted(rows_dir.glob("*.json"))])
    frame.to_parquet(task.out_dir / RECORDS_TABLE, index=False)
    return {"rows": len(frame)}


def report(task: TaskContext) -> dict:
    _step(task)
    run = task.run_dir
    parts = [f"<h1>{json.loads((run / 'manifest.json').read_text())['preset']}</h1>"]
    for table in ("prediction/metrics.parquet", "closed_loop/ensemble.parquet", "closed_loop/seedwise.parquet"):
        if (run / table).exists():
            frame = pd.read_parquet(run / table).drop(columns=["wall_time"], errors="ignore")
            parts.append(f"<h2>{table}</h2>" + frame.to_html(index=False))
    (task.out_dir / "index.html").write_text("\n".join(parts))
    return {"index": "index.html"}


def artifact_digest(run_dir: Path, views=("data", "models", "prediction", "closed_loop", "report")) -> dict[str, str]:
    """sha256 of every result file reachable through the run's views, ignoring timings and wall times."""
    digests = {}
    for view in views:
        root = run_dir / view
        files = [root] if root.is_file() else sorted(Path(d) / f for d, _, names in os.walk(root, followlinks=True)
                                                     for f in names)
        for path in files:
            if path.name in ("_job.json", "pids.txt"):
                continue
            if path.suffix == ".parquet":
                frame = pd.read_parquet(path).drop(columns=["wall_time"], errors="ignore")
                content = frame.to_csv(index=False).encode()
            else:
                content = path.read_bytes()
            digests[str(path.relative_to(run_dir))] = hashlib.sha256(content).hexdigest()
    return digests


# --- generic jobs for graph and executor tests -------------------------------------------------


def echo(task: TaskContext) -> dict:
    """Write the params and the input records it saw; count calls in ``params['ledger']`` if given."""
    inputs = {role: json.loads((path / "value.json").read_text()) for role, path in sorted(task.inputs.items())}
    atomic_write_text(task.out_dir / "value.json", json.dumps({"params": task.params, "inputs": inputs}))
    if "ledger" in task.params:
        with open(task.params["ledger"], "a") as handle:
            handle.write(task.name + "\n")
    return {"ok": True}


def fail(task: TaskContext) -> dict:
    (task.out_dir / "partial.txt").write_text("half")
    raise RuntimeError(f"deliberate failure in {task.params['what']}")


def sleep_job(task: TaskContext) -> dict:
    started = time.time()
    time.sleep(task.params["seconds"])
    return {"started": started, "finished": time.time()}


def resources_probe(task: TaskContext) -> dict:
    assigned = None
    try:
        import ray

        if ray.is_initialized():
            assigned = ray.get_runtime_context().get_assigned_resources()
    except ImportError:
        pass
    return {"cpus": task.cpus, "gpus": task.gpus, "omp": os.environ.get("OMP_NUM_THREADS"), "ray": assigned}
