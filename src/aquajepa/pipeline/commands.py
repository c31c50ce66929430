"""``aquajepa reproduce``: one command from nothing to the report, resumable, local or on Ray."""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import json
import os
import signal
import threading
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import typer
import yaml

from aquajepa.atomic import atomic_write_text
from aquajepa.cli_errors import available_cpus, cap_workers, check_output_dir
from aquajepa.pipeline.config import Preset, PresetError, load_preset
from aquajepa.pipeline.executors import make_executor, run_graph
from aquajepa.pipeline.graph import (
    ARTIFACTS,
    LOGS,
    WORK,
    JobGraph,
    RunResult,
    artifact_exists,
)
from aquajepa.pipeline.manifest import Manifest, ManifestReporter
from aquajepa.pipeline.progress import MultiReporter, Reporter, make_reporter
from aquajepa.pipeline.run_dir import RUN_LOCK, NotARunDir, claim_run_dir
from aquajepa.pipeline.stages import build_jobs

RESOLVED_PRESET = "preset.yaml"


class RunDirBusy(RuntimeError):
    """Another ``reproduce`` holds the run directory."""


@dataclasses.dataclass
class PipelineOutcome:
    run_dir: Path
    graph: JobGraph
    result: RunResult
    manifest_path: Path

    @property
    def report_index(self) -> Path | None:
        index = self.run_dir / "report" / "index.html"
        return index if index.exists() else None


@contextlib.contextmanager
def run_dir_lock(run_dir: Path) -> Iterator[None]:
    """Hold ``RUN/.lock`` for the whole run so two drivers never share one run directory."""
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / RUN_LOCK, "a") as handle:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise RunDirBusy(f"{run_dir} is in use by another `aquajepa reproduce`; wait for it or use "
                             "another --out") from None
        try:
            yield
        finally:
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)


def prune_stale_views(run_dir: Path, graph: JobGraph) -> list[Path]:
    """Remove view symlinks of jobs no longer in the graph (a disabled study must not reach the report)."""
    wanted = {Path(view) for job in graph.jobs.values() for view in job.views}
    removed = []
    for root, dirs, files in os.walk(run_dir):
        rel_root = Path(root).relative_to(run_dir)
        if rel_root == Path("."):
            dirs[:] = [d for d in dirs if d not in (ARTIFACTS, WORK, LOGS)]
        for entry in [*dirs, *files]:
            path = Path(root) / entry
            if path.is_symlink() and rel_root / entry not in wanted:
                path.unlink()
                removed.append(path)
        dirs[:] = [d for d in dirs if not (Path(root) / d).is_symlink()]
    return removed


class Terminated(KeyboardInterrupt):
    """SIGTERM (a cluster scheduler's stop) arrived; handled like Ctrl-C."""


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    # Batch schedulers stop jobs with SIGTERM; turning it into an exception lets the driver stop
    # its workers and mark the manifest instead of vanishing mid-write.
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise Terminated(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def run_pipeline(preset: Preset, run_dir: str | os.PathLike[str], *, executor: str = "local", workers: int = 1,
                 address: str | None = None, reporter: Reporter | None = None,
                 functions: Mapping[str, str] | None = None, overrides: list[str] | None = None,
                 ray_runtime_env: Mapping[str, Any] | None = None) -> PipelineOutcome:
    """Build the preset's graph and run what is missing in ``run_dir``; returns the outcome (a failed
    job does not raise: see ``outcome.result.failures``). ``functions`` replaces stage functions
    (see :func:`~aquajepa.pipeline.stages.build_jobs`); ``ray_runtime_env`` is passed to ``ray.init``
    when this call starts Ray. Raises :class:`RunDirBusy` if another driver holds ``run_dir`` and
    :class:`NotARunDir` (touching nothing) if it holds something other than an aquajepa run."""
    run_dir = Path(run_dir).resolve()
    graph = JobGraph(build_jobs(preset, functions))
    claim_run_dir(run_dir)
    with run_dir_lock(run_dir):
        prune_stale_views(run_dir, graph)
        config = preset.model_dump(mode="json")
        atomic_write_text(run_dir / RESOLVED_PRESET, yaml.safe_dump(config, sort_keys=False))
        pool = make_executor(executor, workers=workers, address=address, ray_runtime_env=ray_runtime_env)
        manifest = Manifest(run_dir, preset.name, config, graph, pool.describe(), overrides)
        manifest.archive_previous()
        manifest.write()
        reporters = MultiReporter([ManifestReporter(manifest), reporter or Reporter()])
        try:
            with _sigterm_as_interrupt():
                result = run_graph(graph, run_dir, pool, reporters)
        except BaseException:
            manifest.data["status"] = "interrupted"
            manifest.write()
            raise
        finally:
            pool.close()
            reporters.close()
    return PipelineOutcome(run_dir=run_dir, graph=graph, result=result, manifest_path=manifest.path)


def describe_plan(graph: JobGraph, run_dir: Path) -> list[str]:
    """One line per job: status (cached/todo), stage, name, key, resources."""
    lines = []
    for name in graph.order:
        job = graph.jobs[name]
        state = "cached" if artifact_exists(run_dir, graph.keys[name]) else "todo"
        lines.append(f"{state:<6} {job.stage:<11} {name:<48} {graph.keys[name]} "
                     f"cpu={job.resources.cpus:g} gpu={job.resources.gpus:g}")
    return lines


def register(app: typer.Typer) -> None:
    """Add this stage's sub-commands to ``app``."""

    @app.command("reproduce")
    def reproduce(
        preset: str = typer.Option("quick", "--preset", "-p", help="Preset name in configs/ (smoke, quick, "
                                   "paper) or a path to a preset YAML file."),
        out: Path = typer.Option(..., "--out", "-o", help="Run directory (created; reused to resume)."),
        overrides: list[str] = typer.Option([], "--set", help="Override a preset key, e.g. --set train.epochs=6 "
                                            "(repeatable; values parsed as YAML)."),
        executor: str = typer.Option("local", "--executor", help="local (process pool) or ray."),
        address: str = typer.Option(None, "--address", help="Ray cluster address (auto, host:6379, "
                                    "ray://host:10001); default starts a local Ray."),
        workers: int = typer.Option(available_cpus(), "--workers", "-w",
                                    help="Local worker processes (= CPU slots); with a local Ray, its CPUs."),
        quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress display; print failures and "
                                   "the report path only."),
        json_log: bool = typer.Option(False, "--json-log", help="One JSON object per event on stdout."),
        dry_run: bool = typer.Option(False, "--dry-run", help="Print the jobs and which are cached; run nothing."),
    ) -> None:
        """Collect -> train (every method x seed) -> prediction evaluation -> closed-loop studies -> report.

        Each job's output is an artifact keyed by the hash of the configuration that made it:
        rerunning skips what exists, and a killed run resumes where it stopped.
        """
        if executor not in ("local", "ray"):
            raise typer.BadParameter(f"must be 'local' or 'ray', got {executor!r}", param_hint="--executor")
        # Capped at this machine's CPUs, except on a remote Ray cluster, which has its own.
        workers = cap_workers(workers, local=executor == "local" or address is None)
        check_output_dir(out)
        try:
            config = load_preset(preset, overrides)
        except PresetError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        if dry_run:
            graph = JobGraph(build_jobs(config))
            for line in describe_plan(graph, out.resolve()):
                typer.echo(line)
            return
        try:  # the reporter is the first to write into --out: it claims the folder as a run
            reporter = make_reporter(out, quiet=quiet, json_log=json_log)
        except NotARunDir as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(2) from None
        try:
            outcome = run_pipeline(config, out, executor=executor, workers=workers, address=address,
                                   reporter=reporter, overrides=list(overrides))
        except RunDirBusy as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(3) from None
        except KeyboardInterrupt:
            typer.echo(f"interrupted; rerun the same command to resume ({out})", err=True)
            raise typer.Exit(130) from None
        except RuntimeError as exc:  # e.g. the Ray executor without Ray installed
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from None
        result = outcome.result
        if result.failures:
            for failure in result.failures:
                typer.echo(f"error: {failure}", err=True)
            skipped = sum(s == "skipped" for s in result.status.values())
            typer.echo(f"{len(result.failures)} job(s) failed, {skipped} not started; fix and rerun the same "
                       "command to resume.", err=True)
            raise typer.Exit(1)
        final = str(outcome.report_index or outcome.run_dir)
        typer.echo(json.dumps({"event": "report", "path": final}) if json_log else final)
