"""Executors (a local process pool or Ray) and the scheduler that drives a job graph through one.

Both executors run the same :func:`aquajepa.pipeline.graph.execute_job` on the same picklable job
specs, so a graph gives the same artifacts on either. The local pool admits jobs while their CPU
and GPU requests fit its capacity; Ray does its own admission from ``num_cpus``/``num_gpus``.
Ray needs ``run_dir`` on a filesystem every node sees (NFS, Lustre, a shared volume).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import ctypes
import multiprocessing
import os
import shutil
import signal
import subprocess
import time
import warnings
from collections.abc import Hashable, Mapping
from pathlib import Path
from typing import Any

from aquajepa.pipeline.graph import (
    JobFailed,
    JobGraph,
    Resources,
    RunResult,
    artifact_exists,
    execute_job,
    job_spec,
    link_views,
    read_record,
)
from aquajepa.pipeline.progress import Reporter


def detect_gpus() -> int:
    """GPUs visible to this process, without importing torch (``CUDA_VISIBLE_DEVICES``, ``nvidia-smi -L``)."""
    visible = os.environ.get("CUDA_VISIBLE_DEVICES")
    if visible is not None:
        return len([d for d in visible.split(",") if d.strip() and d.strip() != "-1"])
    if shutil.which("nvidia-smi") is None:
        return 0
    try:
        out = subprocess.run(["nvidia-smi", "-L"], capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return 0
    return sum(1 for line in out.stdout.splitlines() if line.startswith("GPU "))


class _Granter:
    """Clamps requests to what exists, so a GPU preset still runs on a CPU-only machine (warned once)."""

    def __init__(self, cpus: float, gpus: float, where: str):
        self.cpus, self.gpus, self.where = cpus, gpus, where
        self._warned = False

    def __call__(self, request: Resources, job: str) -> Resources:
        granted = Resources(cpus=min(request.cpus, self.cpus), gpus=min(request.gpus, self.gpus))
        if granted.gpus < request.gpus and not self._warned:
            self._warned = True
            warnings.warn(f"job {job} asks for {request.gpus:g} GPU but {self.where} has {self.gpus:g}; "
                          "GPU requests are clamped to what exists", RuntimeWarning, stacklevel=3)
        return granted


def _die_with_parent() -> None:
    # A pool worker must not outlive a killed driver: an orphan still writing into a work directory
    # would race the rerun. PR_SET_PDEATHSIG (Linux) delivers SIGKILL when the parent exits.
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG
    # Ctrl-C goes to the driver, which cancels the pool; workers should not each print a traceback.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


class LocalExecutor:
    """A pool of ``workers`` processes (spawned, so no state leaks from the driver).

    Capacity is ``workers`` CPU slots and the GPUs visible here; a job asking for more than the
    machine has is granted what there is (with a warning), so a GPU preset still runs on a laptop.
    """

    kind = "local"

    def __init__(self, workers: int = 1, gpus: int | None = None):
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self.capacity = Resources(cpus=float(workers), gpus=float(detect_gpus() if gpus is None else gpus))
        self.grant = _Granter(self.capacity.cpus, self.capacity.gpus, "this machine")
        self._pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("spawn"), initializer=_die_with_parent)

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "workers": self.workers, "cpus": self.capacity.cpus, "gpus": self.capacity.gpus}

    def submit(self, spec: Mapping[str, Any]) -> Hashable:
        return self._pool.submit(execute_job, spec)

    def wait(self, handles: list[Hashable], timeout: float) -> list[Hashable]:
        done, _ = concurrent.futures.wait(handles, timeout=timeout, return_when=concurrent.futures.FIRST_COMPLETED)
        return [h for h in handles if h in done]

    def result(self, handle: Any, name: str) -> dict[str, Any]:
        try:
            return handle.result()
        except JobFailed:
            raise
        except concurrent.futures.process.BrokenProcessPool as exc:
            raise JobFailed(name, f"worker process died: {exc}", "") from None

    def close(self, abort: bool = False) -> None:
        if abort:
            # Stop running jobs now; their work directories are cleaned or resumed on the next run.
            for process in list(getattr(self._pool, "_processes", {}).values()):
                with contextlib.suppress(Exception):
                    process.kill()
        self._pool.shutdown(wait=not abort, cancel_futures=True)


class RayExecutor:
    """Runs each job as a Ray task with ``num_cpus``/``num_gpus`` from the job's resource request.

    Connects to ``address`` (``auto``, ``ray://host:10001``, ``host:6379``) or starts a local Ray
    when ``address`` is None; reuses an already initialized Ray session (and then leaves it open).
    """

    kind = "ray"
    capacity = None  # Ray admits tasks itself

    def __init__(self, address: str | None = None, runtime_env: Mapping[str, Any] | None = None,
                 num_cpus: int | None = None):
        try:
            import ray
        except ImportError:
            raise RuntimeError("the Ray executor needs Ray: pip install 'aquajepa[ray]'") from None
        self._ray = ray
        self._owns_session = not ray.is_initialized()
        if self._owns_session:
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if runtime_env:
                kwargs["runtime_env"] = dict(runtime_env)
            if address is None and num_cpus is not None:
                kwargs["num_cpus"] = num_cpus
            ray.init(address=address, **kwargs)
        resources = ray.cluster_resources()
        self.cluster = {"cpus": float(resources.get("CPU", 0)), "gpus": float(resources.get("GPU", 0))}
        self.address = address
        self.grant = _Granter(max(self.cluster["cpus"], 1.0), self.cluster["gpus"], "the Ray cluster")
        self._remote = ray.remote(execute_job)

    def describe(self) -> dict[str, Any]:
        return {"kind": self.kind, "address": self.address or "local", **self.cluster}

    def submit(self, spec: Mapping[str, Any]) -> Hashable:
        return self._remote.options(num_cpus=spec["cpus"], num_gpus=spec["gpus"],
                                    name=spec["name"]).remote(dict(spec))

    def wait(self, handles: list[Hashable], timeout: float) -> list[Hashable]:
        ready, rest = self._ray.wait(handles, num_returns=1, timeout=timeout, fetch_local=False)
        if ready and rest:
            more, _ = self._ray.wait(rest, num_returns=len(rest), timeout=0, fetch_local=False)
            ready += more
        return ready

    def result(self, handle: Any, name: str) -> dict[str, Any]:
        try:
            return self._ray.get(handle)
        except JobFailed:  # Ray re-raises the task's exception as a subclass of its type
            raise
        except self._ray.exceptions.RayError as exc:
            raise JobFailed(name, f"Ray task failed: {exc}", "") from None

    def close(self, abort: bool = False) -> None:
        if self._owns_session:
            self._ray.shutdown()


def make_executor(kind: str, workers: int = 1, address: str | None = None,
                  ray_runtime_env: Mapping[str, Any] | None = None) -> LocalExecutor | RayExecutor:
    """``local`` (process pool of ``workers``) or ``ray`` (at ``address``; a local Ray with ``workers``
    CPUs if None)."""
    if kind == "local":
        return LocalExecutor(workers=workers)
    if kind == "ray":
        return RayExecutor(address=address, runtime_env=ray_runtime_env,
                           num_cpus=workers if address is None else None)
    raise ValueError(f"executor must be 'local' or 'ray', got {kind!r}")


def _fits(used: Resources, extra: Resources, capacity: Resources) -> bool:
    eps = 1e-9
    return (used.cpus + extra.cpus <= capacity.cpus + eps) and (used.gpus + extra.gpus <= capacity.gpus + eps)


def _add(a: Resources, b: Resources, sign: float = 1.0) -> Resources:
    return Resources(cpus=a.cpus + sign * b.cpus, gpus=a.gpus + sign * b.gpus)


def run_graph(graph: JobGraph, run_dir: Path, executor: LocalExecutor | RayExecutor,
              reporter: Reporter | None = None, poll_s: float = 0.2) -> RunResult:
    """Run every job whose artifact does not exist yet, in dependency order, through ``executor``.

    After a failure no new job starts; running jobs finish (their artifacts are kept) and the
    failures are returned. Views are linked for every cached and finished job.
    """
    run_dir = Path(run_dir)
    reporter = reporter or Reporter()
    started = time.time()
    status: dict[str, str] = {}
    records: dict[str, dict[str, Any]] = {}
    for name in graph.order:
        if artifact_exists(run_dir, graph.keys[name]):
            status[name] = "cached"
            records[name] = read_record(run_dir, graph.keys[name])
            link_views(run_dir, graph.jobs[name], graph.keys[name])
    reporter.run_started(graph, status)

    stage_jobs = {stage: [n for n in graph.order if graph.jobs[n].stage == stage] for stage in graph.stages()}
    stage_first_start: dict[str, float] = {}
    timings: dict[str, dict[str, Any]] = {}

    def close_stage_if_done(stage: str) -> None:
        names = stage_jobs[stage]
        if stage in timings or any(status.get(n) not in ("cached", "run", "failed") for n in names):
            return
        ran = [records[n] for n in names if status[n] == "run"]
        timings[stage] = {
            "jobs": len(names), "run": len(ran), "cached": sum(status[n] == "cached" for n in names),
            "failed": sum(status[n] == "failed" for n in names),
            "wall_s": (time.time() - stage_first_start[stage]) if stage in stage_first_start else 0.0,
            "task_s": sum(r["duration_s"] for r in ran),
            # What every job of the stage cost when it was made (cached ones included): for projections.
            "task_s_all": sum(records[n]["duration_s"] for n in names if n in records),
        }
        reporter.stage_finished(stage, timings[stage])

    for stage in stage_jobs:
        close_stage_if_done(stage)

    pending = [n for n in graph.launch_order() if n not in status]
    running: dict[Hashable, tuple[str, Resources]] = {}
    used = Resources(0.0, 0.0)
    failures: list[JobFailed] = []
    try:
        while True:
            if not failures:
                for name in list(pending):
                    job = graph.jobs[name]
                    if any(status.get(dep) not in ("cached", "run") for dep in job.deps.values()):
                        continue
                    granted = executor.grant(job.resources, name)
                    capacity = executor.capacity
                    if capacity is not None and running and not _fits(used, granted, capacity):
                        continue
                    handle = executor.submit(job_spec(graph, name, run_dir, granted))
                    running[handle] = (name, granted)
                    used = _add(used, granted)
                    pending.remove(name)
                    stage_first_start.setdefault(job.stage, time.time())
                    reporter.job_started(name, job.stage)
            if not running:
                break
            for handle in executor.wait(list(running), timeout=poll_s):
                name, granted = running.pop(handle)
                used = _add(used, granted, -1.0)
                stage = graph.jobs[name].stage
                try:
                    record = executor.result(handle, name)
                except JobFailed as exc:
                    status[name] = "failed"
                    failures.append(exc)
                    reporter.job_failed(name, stage, exc)
                else:
                    status[name] = "run"
                    records[name] = record
                    link_views(run_dir, graph.jobs[name], graph.keys[name])
                    reporter.job_finished(name, stage, record)
                close_stage_if_done(stage)
    except BaseException:
        executor.close(abort=True)
        raise
    for name in pending:
        status[name] = "skipped"
    result = RunResult(status=status, records=records, failures=failures, stage_timings=timings,
                       started=started, finished=time.time())
    reporter.run_finished(result)
    return result


def project_makespan(graph: JobGraph, durations: Mapping[str, float], cpus: float, gpus: float = 0.0) -> float:
    """Wall time (s) of ``graph`` on a machine or cluster with ``cpus`` CPU and ``gpus`` GPU slots,
    given each job's duration (s), by the same greedy admission as :func:`run_graph` (jobs in
    dependency order, started as soon as their inputs exist and their request fits). Pure; for
    projecting a preset's time from measured per-task costs (e.g. a manifest's job durations)."""
    import heapq

    missing = [n for n in graph.order if n not in durations]
    if missing:
        raise ValueError(f"no duration for job(s) {', '.join(missing[:5])}")
    capacity = Resources(cpus=cpus, gpus=gpus)
    grant = _Granter(cpus, gpus, "the projected machine")
    finished: set[str] = set()
    pending = graph.launch_order()
    running: list[tuple[float, int, str, Resources]] = []  # (end time, tie-break, name, granted)
    used, now, counter = Resources(0.0, 0.0), 0.0, 0
    while pending or running:
        for name in list(pending):
            job = graph.jobs[name]
            if any(dep not in finished for dep in job.deps.values()):
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                granted = grant(job.resources, name)
            if running and not _fits(used, granted, capacity):
                continue
            heapq.heappush(running, (now + float(durations[name]), counter, name, granted))
            counter += 1
            used = _add(used, granted)
            pending.remove(name)
        now, _, name, granted = heapq.heappop(running)
        used = _add(used, granted, -1.0)
        finished.add(name)
    return now
