"""The resumable, artifact-keyed job graph.

Every job produces one directory artifact at ``RUN/artifacts/<key>/``, where ``key`` is the hash
of the job's function, its configuration slice and the keys of its inputs. A job runs in
``RUN/.work/<key>/`` and is published by one atomic ``rename`` after its record ``_job.json`` is
written; a job whose artifact exists is skipped. Hence a kill at any moment leaves either a
complete artifact or none (never a partial one), and a rerun finishes the rest without
duplicating anything. Human-readable paths (``RUN/models/<method>/seed<S>``, ``RUN/closed_loop/
ensemble.parquet``, ...) are symlinks into ``artifacts/``, swapped atomically.

A stage function has the signature ``fn(task: TaskContext) -> dict | None``; it writes its
outputs under ``task.out_dir`` and may return a small JSON-able summary.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import hashlib
import importlib
import json
import os
import re
import shutil
import socket
import sys
import time
import traceback
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from aquajepa.atomic import atomic_write_json, remove_torn_temporaries

GRAPH_SCHEMA = 1  # bump to invalidate every artifact key when the artifact layout changes
RECORD_NAME = "_job.json"
ARTIFACTS = "artifacts"
WORK = ".work"
LOGS = "logs"


class GraphError(ValueError):
    """The job graph is malformed (duplicate name, unknown dependency, cycle)."""


class JobFailed(RuntimeError):
    """A job's stage function raised; carries the job name, the traceback text and the log file."""

    def __init__(self, name: str, detail: str, log_path: str):
        super().__init__(name, detail, log_path)
        self.name, self.detail, self.log_path = name, detail, log_path

    def __str__(self) -> str:
        last = self.detail.strip().splitlines()[-1] if self.detail.strip() else "unknown error"
        return f"job {self.name} failed: {last} (log: {self.log_path})"


@dataclasses.dataclass(frozen=True)
class Resources:
    """Per-task request: CPU cores and GPUs (fractions allowed, as in Ray)."""

    cpus: float = 1.0
    gpus: float = 0.0


@dataclasses.dataclass(frozen=True)
class Job:
    """One node of the graph.

    name: unique id such as ``train/aquajepa_base/seed11``. stage: the group it is displayed and
    timed under. func: ``"package.module:function"`` (a string, so a job pickles trivially to any
    process or Ray worker). params: the JSON-able configuration slice, hashed into the key.
    deps: role -> name of the job whose artifact is that input. options: passed to the function
    but not hashed (parallelism, anything that does not change the result). views: run-dir path
    -> path inside the artifact (``"."`` = the whole artifact), made as symlinks. resumable: the
    function can continue from what it left in its work directory after a kill (otherwise the
    work directory is wiped before each attempt). version: bump when the function's output for
    the same params changes. code: fingerprint of the source the function's output depends on
    (:func:`source_fingerprint`), so an artifact made by older code is not reused. priority: among
    jobs ready at the same time, higher starts first (long jobs first shortens the run); not hashed.
    """

    name: str
    stage: str
    func: str
    params: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    deps: Mapping[str, str] = dataclasses.field(default_factory=dict)
    resources: Resources = Resources()
    options: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    views: Mapping[str, str] = dataclasses.field(default_factory=dict)
    resumable: bool = False
    version: int = 1
    code: str = ""
    priority: int = 0


@dataclasses.dataclass
class RunResult:
    """Outcome of one pass over the graph: per-job status (``cached``, ``run``, ``failed``, ``skipped``)."""

    status: dict[str, str]
    records: dict[str, dict[str, Any]]
    failures: list[JobFailed]
    stage_timings: dict[str, dict[str, Any]]
    started: float
    finished: float

    @property
    def ok(self) -> bool:
        return not self.failures and all(s in ("cached", "run") for s in self.status.values())


@dataclasses.dataclass
class TaskContext:
    """What a stage function receives: its params, input artifact directories and where to write."""

    name: str
    key: str
    params: dict[str, Any]
    inputs: dict[str, Path]
    out_dir: Path
    run_dir: Path
    options: dict[str, Any]
    cpus: float
    gpus: float


def canonical_json(value: Any) -> str:
    """Deterministic JSON (sorted keys, no whitespace) used for hashing."""
    return json.dumps(value, sort_keys=True, separators=(",", ":"), allow_nan=False, default=_jsonable)


def _jsonable(value: Any) -> Any:
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, tuple | set | frozenset):
        return sorted(value) if isinstance(value, set | frozenset) else list(value)
    raise TypeError(f"job params must be JSON-able; got {type(value).__name__}: {value!r}")


def job_key(job: Job, dep_keys: Mapping[str, str]) -> str:
    """Hash (20 hex digits) of the function, its version, params and the keys of its inputs by role."""
    payload = {"schema": GRAPH_SCHEMA, "func": job.func, "version": job.version, "code": job.code,
               "params": job.params, "deps": {role: dep_keys[role] for role in sorted(dep_keys)}}
    return hashlib.sha256(canonical_json(payload).encode()).hexdigest()[:20]


# Below a source directory, everything is source except byte-code caches, compiled by-products
# and hidden (editor, OS, tool) files: a stage builds from its .cpp kernels and .yaml data as
# much as from its .py files, and a stray file only costs a rerun, while a missed one reuses
# an artifact made by other code.
_NOT_SOURCE_DIRS = frozenset({"__pycache__"})
_NOT_SOURCE_SUFFIXES = (".pyc", ".pyo", ".so", ".pyd", ".o", "~")


def _source_files(directory: Path) -> list[Path]:
    """Every source file below ``directory`` (sorted; see ``_NOT_SOURCE_*``)."""
    files = []
    for path in directory.rglob("*"):
        parts = path.relative_to(directory).parts
        if any(part in _NOT_SOURCE_DIRS or part.startswith(".") for part in parts):
            continue
        if path.is_file() and not path.name.endswith(_NOT_SOURCE_SUFFIXES):
            files.append(path)
    return sorted(files)


def source_fingerprint(directories: Iterable[Path]) -> str:
    """sha256 (16 hex digits) over every source file below ``directories`` (relative names and
    contents): ``.py``, the C++ kernels, YAML package data and anything else except caches. An
    entry that is a file (a single module) counts as itself."""
    digest = hashlib.sha256()
    for directory in sorted(Path(d) for d in directories):
        files = [directory] if directory.is_file() else _source_files(directory)
        for path in files:
            name = directory.name if path == directory else f"{directory.name}/{path.relative_to(directory)}"
            digest.update(f"{name}\0".encode())
            digest.update(hashlib.sha256(path.read_bytes()).digest())
    return digest.hexdigest()[:16]


class JobGraph:
    """A validated DAG of jobs with their artifact keys, in a deterministic topological order."""

    def __init__(self, jobs: Iterable[Job]):
        self.jobs: dict[str, Job] = {}
        for job in jobs:
            if job.name in self.jobs:
                raise GraphError(f"duplicate job name {job.name!r}")
            self.jobs[job.name] = job
        for job in self.jobs.values():
            for role, dep in job.deps.items():
                if dep not in self.jobs:
                    raise GraphError(f"job {job.name!r}: input {role!r} names unknown job {dep!r}")
        self.order = self._topological_order()
        self.keys: dict[str, str] = {}
        for name in self.order:
            job = self.jobs[name]
            self.keys[name] = job_key(job, {role: self.keys[dep] for role, dep in job.deps.items()})
        seen: dict[str, str] = {}
        for name, key in self.keys.items():
            if key in seen:
                raise GraphError(f"jobs {seen[key]!r} and {name!r} have identical function, params and inputs")
            seen[key] = name

    def _topological_order(self) -> list[str]:
        # Kahn's algorithm, ties broken by insertion order, so the order is reproducible.
        remaining = {name: set(job.deps.values()) for name, job in self.jobs.items()}
        order: list[str] = []
        while remaining:
            ready = [name for name, deps in remaining.items() if not deps]
            if not ready:
                raise GraphError(f"dependency cycle among {', '.join(sorted(remaining))}")
            for name in ready:
                order.append(name)
                del remaining[name]
            for deps in remaining.values():
                deps.difference_update(ready)
        return order

    def launch_order(self) -> list[str]:
        """The order in which ready jobs are started: by priority (high first), then dependency order."""
        position = {name: i for i, name in enumerate(self.order)}
        return sorted(self.order, key=lambda name: (-self.jobs[name].priority, position[name]))

    def stages(self) -> list[str]:
        """Stage names in the order their first job was added (the pipeline's order)."""
        return list(dict.fromkeys(job.stage for job in self.jobs.values()))

    def __len__(self) -> int:
        return len(self.jobs)


# --------------------------------------------------------------------------------------------
# Artifact store (used by the driver and by workers; everything is a plain path under run_dir)


def artifact_dir(run_dir: Path, key: str) -> Path:
    return Path(run_dir) / ARTIFACTS / key


def artifact_exists(run_dir: Path, key: str) -> bool:
    """An artifact exists once its directory holds the record; the rename makes that atomic."""
    return (artifact_dir(run_dir, key) / RECORD_NAME).is_file()


def read_record(run_dir: Path, key: str) -> dict[str, Any]:
    return json.loads((artifact_dir(run_dir, key) / RECORD_NAME).read_text())


def atomic_symlink(target: Path, link: Path) -> None:
    """Point ``link`` at ``target`` (relative link), replacing any previous link atomically."""
    link = Path(link)
    link.parent.mkdir(parents=True, exist_ok=True)
    if link.exists() and not link.is_symlink():
        # Something else wrote here (e.g. `aquajepa report RUN` by hand): keep it, under a new name.
        kept = link.with_name(f"{link.name}.replaced-{time.strftime('%Y%m%d-%H%M%S')}")
        os.rename(link, kept)
        warnings.warn(f"{link} was not made by the pipeline; kept as {kept.name}", RuntimeWarning, stacklevel=2)
    relative = os.path.relpath(target, link.parent)
    tmp = link.parent / f".{link.name}.{os.getpid()}.link"
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)
    os.symlink(relative, tmp)
    os.replace(tmp, link)


def link_views(run_dir: Path, job: Job, key: str) -> None:
    """Make the job's human-readable views point into its artifact (a view of an output the job did
    not produce, e.g. trajectories of a stage that saves none, is removed rather than left dangling)."""
    base = artifact_dir(run_dir, key)
    for view, inner in job.views.items():
        target, link = (base if inner in ("", ".") else base / inner), Path(run_dir) / view
        if target.exists():
            atomic_symlink(target, link)
        elif link.is_symlink():
            link.unlink()


def safe_name(name: str) -> str:
    """A job name as a file name (``train/aquajepa_base/seed11`` -> ``train__aquajepa_base__seed11``)."""
    return re.sub(r"[^A-Za-z0-9_.=-]+", "__", name)


@contextlib.contextmanager
def file_lock(path: Path) -> Iterator[None]:
    """An exclusive ``flock`` on ``path`` (blocking), released on exit or when the process dies."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as handle:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)


@contextlib.contextmanager
def redirect_output(log_path: Path) -> Iterator[None]:
    """Send this process's stdout and stderr (file descriptors 1 and 2) to ``log_path`` while inside."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    with open(log_path, "a") as log:
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])


def resolve_function(dotted: str) -> Callable[[TaskContext], Any]:
    """``"package.module:function"`` -> the function."""
    module_name, sep, attr = dotted.partition(":")
    if not sep:
        raise GraphError(f"stage function {dotted!r} must look like 'package.module:function'")
    return getattr(importlib.import_module(module_name), attr)


def _limit_threads(cpus: float) -> None:
    # Honour the CPU request inside the task: BLAS/OpenMP read the variables at first import,
    # torch can also be told later if the worker already imported it.
    threads = max(1, int(cpus))
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(threads)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(threads)


def execute_job(spec: Mapping[str, Any]) -> dict[str, Any]:
    """Run one job inside a worker (any process, any host sharing ``run_dir``) and publish its artifact.

    ``spec`` is :func:`job_spec`'s plain dict. Returns the job record (also stored as
    ``_job.json``). Safe against concurrent duplicates: a per-key lock serializes attempts and
    the second finds the artifact already published.
    """
    run_dir = Path(spec["run_dir"])
    name, key = spec["name"], spec["key"]
    final = artifact_dir(run_dir, key)
    work = run_dir / WORK / key
    log_path = run_dir / LOGS / f"{safe_name(name)}.log"
    with file_lock(run_dir / WORK / f"{key}.lock"):
        if artifact_exists(run_dir, key):
            return {**read_record(run_dir, key), "duplicate": True}
        if not spec["resumable"] and work.exists():
            shutil.rmtree(work)  # leftovers of a killed attempt of a function that cannot resume
        work.mkdir(parents=True, exist_ok=True)
        remove_torn_temporaries(work)  # a killed attempt's half-written files never reach the artifact
        _limit_threads(spec["cpus"])
        task = TaskContext(name=name, key=key, params=dict(spec["params"]),
                           inputs={role: Path(p) for role, p in spec["inputs"].items()}, out_dir=work,
                           run_dir=run_dir, options=dict(spec["options"]), cpus=spec["cpus"],
                           gpus=spec["gpus"])
        started = time.time()
        try:
            with redirect_output(log_path):
                summary = resolve_function(spec["func"])(task)
        except BaseException as exc:  # noqa: BLE001 - reported to the driver as text (picklable)
            detail = "".join(traceback.format_exception(exc))
            with contextlib.suppress(OSError), open(log_path, "a") as log:
                log.write(detail)
            raise JobFailed(name, detail, str(log_path)) from None
        finished = time.time()
        record = {"name": name, "key": key, "stage": spec["stage"], "func": spec["func"],
                  "params": spec["params"], "inputs": spec["input_keys"], "summary": summary,
                  "started": started, "finished": finished, "duration_s": finished - started,
                  "host": socket.gethostname(), "pid": os.getpid(), "cpus": spec["cpus"], "gpus": spec["gpus"]}
        remove_torn_temporaries(work)
        atomic_write_json(work / RECORD_NAME, record, default=_jsonable)
        final.parent.mkdir(parents=True, exist_ok=True)
        os.rename(work, final)  # the commit point: before it there is no artifact, after it a whole one
        return record


def job_spec(graph: JobGraph, name: str, run_dir: Path, resources: Resources | None = None) -> dict[str, Any]:
    """The plain, picklable description of one job that :func:`execute_job` runs."""
    job = graph.jobs[name]
    granted = resources or job.resources
    return {"run_dir": str(run_dir), "name": name, "key": graph.keys[name], "stage": job.stage,
            "func": job.func, "params": json.loads(canonical_json(job.params)), "options": dict(job.options),
            "inputs": {role: str(artifact_dir(run_dir, graph.keys[dep])) for role, dep in job.deps.items()},
            "input_keys": {role: graph.keys[dep] for role, dep in job.deps.items()},
            "resumable": job.resumable, "cpus": granted.cpus, "gpus": granted.gpus}
