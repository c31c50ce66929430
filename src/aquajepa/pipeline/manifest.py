"""The run manifest ``RUN/manifest.json``: what was run, with what, where, and how long it took.

Holds the validated preset and its hash, every job's artifact key and status, the seeds, per-stage
timings, package and dependency versions, and a description of the machine. Written atomically
at the start of a run and rewritten as stages finish, so it is never half-written.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata
import json
import os
import platform
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from aquajepa.atomic import atomic_write_json
from aquajepa.pipeline.graph import JobGraph, RunResult, canonical_json, read_record
from aquajepa.pipeline.progress import Reporter

MANIFEST_SCHEMA = 1
MANIFEST_NAME = "manifest.json"

# The distributions whose versions can change results (plus the package itself).
TRACKED_PACKAGES = ("aquajepa", "numpy", "torch", "mujoco", "gymnasium", "zarr", "numcodecs", "safetensors",
                    "pandas", "pyarrow", "scipy", "matplotlib", "pydantic", "pyyaml", "rich", "typer",
                    "rosbags", "pillow", "ray")


def package_versions(names: tuple[str, ...] = TRACKED_PACKAGES) -> dict[str, str | None]:
    """Installed version of each distribution (None when absent), read from metadata without importing."""
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for name in names:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def _cpu_model() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


def _memory_gib() -> float | None:
    with contextlib.suppress(OSError, ValueError, IndexError):
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return round(int(line.split()[1]) / 2**20, 1)
    return None


def _gpus() -> list[str]:
    if shutil.which("nvidia-smi") is None:
        return []
    with contextlib.suppress(OSError, subprocess.TimeoutExpired):
        out = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=10, check=False)
        return [line.strip() for line in out.stdout.splitlines() if line.strip()]
    return []


def machine_info() -> dict[str, Any]:
    """Host, OS, CPU model and count, memory (GiB) and GPUs of the driver machine."""
    return {"hostname": socket.gethostname(), "platform": platform.platform(), "machine": platform.machine(),
            "cpu": _cpu_model(), "cpu_count": os.cpu_count(), "memory_gib": _memory_gib(), "gpus": _gpus()}


def code_revision(start: Path | None = None) -> str | None:
    """The git commit of the source tree (read-only ``git rev-parse``), with ``+dirty`` if modified."""
    root = Path(start or __file__).resolve().parent
    if shutil.which("git") is None:
        return None
    with contextlib.suppress(OSError, subprocess.TimeoutExpired):
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10, check=False)
        if head.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=False)
        return head.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    return None


def config_hash(config: dict[str, Any]) -> str:
    """sha256 of the canonical JSON of a configuration (16 hex digits)."""
    return hashlib.sha256(canonical_json(config).encode()).hexdigest()[:16]


def seeds_of(config: dict[str, Any]) -> dict[str, Any]:
    """Every seed that decides the results of a preset."""
    closed_loop = config.get("closed_loop", {})
    return {"data": config.get("data", {}).get("seed"), "train": config.get("train", {}).get("seeds"),
            "ensemble_members": closed_loop.get("ensemble", {}).get("seeds"),
            "seedwise": closed_loop.get("seedwise", {}).get("seeds"),
            "closed_loop_replicates": closed_loop.get("replicates")}


class Manifest:
    """Accumulates the run's facts and rewrites ``manifest.json`` atomically on :meth:`write`."""

    def __init__(self, run_dir: Path, preset_name: str, config: dict[str, Any], graph: JobGraph,
                 executor: dict[str, Any], overrides: list[str] | None = None):
        self.path = Path(run_dir) / MANIFEST_NAME
        self.graph = graph
        self.data: dict[str, Any] = {
            "schema_version": MANIFEST_SCHEMA, "preset": preset_name, "overrides": list(overrides or []),
            "config": config, "config_hash": config_hash(config), "seeds": seeds_of(config),
            "status": "running", "started": time.time(), "finished": None,
            "command": [Path(sys.argv[0]).name, *sys.argv[1:]], "executor": executor,
            "code_revision": code_revision(),
            "code_fingerprints": {job.stage: job.code for job in graph.jobs.values() if job.code},
            "versions": package_versions(), "machine": machine_info(),
            "jobs": {name: {"stage": graph.jobs[name].stage, "key": graph.keys[name], "status": "pending"}
                     for name in graph.order},
            "stages": {},
        }

    def job_done(self, name: str, status: str, record: dict[str, Any] | None) -> None:
        entry = self.data["jobs"][name]
        entry["status"] = status
        if record is not None:
            entry.update(duration_s=record.get("duration_s"), host=record.get("host"), cpus=record.get("cpus"),
                         gpus=record.get("gpus"))

    def stage_done(self, stage: str, timing: dict[str, Any]) -> None:
        self.data["stages"][stage] = timing

    def finish(self, ok: bool) -> None:
        self.data["status"] = "complete" if ok else "failed"
        self.data["finished"] = time.time()
        self.data["wall_s"] = self.data["finished"] - self.data["started"]

    def archive_previous(self) -> Path | None:
        """Keep an earlier invocation's manifest (a resumed run's first part) as ``logs/manifest.<t>.json``."""
        if not self.path.is_file():
            return None
        try:
            started = json.loads(self.path.read_text()).get("started", 0)
        except (OSError, json.JSONDecodeError):
            started = self.path.stat().st_mtime
        target = self.path.parent / "logs" / f"manifest.{int(started)}.json"
        target.parent.mkdir(parents=True, exist_ok=True)
        os.replace(self.path, target)
        return target

    def write(self) -> Path:
        atomic_write_json(self.path, self.data, default=str)
        return self.path


class ManifestReporter(Reporter):
    """Keeps ``manifest.json`` current: rewritten after every job and stage, finished with the run."""

    def __init__(self, manifest: Manifest):
        self.manifest = manifest

    def run_started(self, graph: JobGraph, status: dict[str, str]) -> None:
        for name, state in status.items():
            self.manifest.job_done(name, state, read_record(self.manifest.path.parent, graph.keys[name]))
        self.manifest.write()

    def job_finished(self, name: str, stage: str, record: dict[str, Any]) -> None:
        self.manifest.job_done(name, "run", record)
        self.manifest.write()

    def job_failed(self, name: str, stage: str, error: Exception) -> None:
        self.manifest.job_done(name, "failed", None)
        self.manifest.data["jobs"][name]["error"] = str(error)
        self.manifest.write()

    def stage_finished(self, stage: str, timing: dict[str, Any]) -> None:
        self.manifest.stage_done(stage, timing)
        self.manifest.write()

    def run_finished(self, result: RunResult) -> None:
        for name, state in result.status.items():
            if state == "skipped":
                self.manifest.job_done(name, state, None)
        self.manifest.finish(result.ok)
        self.manifest.write()
