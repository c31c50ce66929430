"""Progress reporting for a pipeline run: a rich display, quiet mode, JSON lines, and the event log.

One overall bar counts every job of the graph (cached ones complete from the start) and one row
per stage shows its done/total and elapsed time; a line with each stage's timing is logged when
the stage completes. ``JsonReporter`` writes one JSON object per event for cluster logs; the
run directory always gets the same events in ``logs/events.jsonl``.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from aquajepa.pipeline.run_dir import claim_run_dir

if TYPE_CHECKING:
    from aquajepa.pipeline.graph import JobGraph, RunResult


class Reporter:
    """Receives pipeline events; the base class ignores them all."""

    def run_started(self, graph: JobGraph, status: dict[str, str]) -> None: ...

    def job_started(self, name: str, stage: str) -> None: ...

    def job_finished(self, name: str, stage: str, record: dict[str, Any]) -> None: ...

    def job_failed(self, name: str, stage: str, error: Exception) -> None: ...

    def stage_finished(self, stage: str, timing: dict[str, Any]) -> None: ...

    def run_finished(self, result: RunResult) -> None: ...

    def message(self, text: str) -> None: ...

    def close(self) -> None: ...


class MultiReporter(Reporter):
    """Forwards every event to each reporter in turn."""

    def __init__(self, reporters: Iterable[Reporter]):
        self.reporters = list(reporters)

    def _each(self, method: str, *args: Any) -> None:
        for reporter in self.reporters:
            getattr(reporter, method)(*args)

    def run_started(self, graph: JobGraph, status: dict[str, str]) -> None:
        self._each("run_started", graph, status)

    def job_started(self, name: str, stage: str) -> None:
        self._each("job_started", name, stage)

    def job_finished(self, name: str, stage: str, record: dict[str, Any]) -> None:
        self._each("job_finished", name, stage, record)

    def job_failed(self, name: str, stage: str, error: Exception) -> None:
        self._each("job_failed", name, stage, error)

    def stage_finished(self, stage: str, timing: dict[str, Any]) -> None:
        self._each("stage_finished", stage, timing)

    def run_finished(self, result: RunResult) -> None:
        self._each("run_finished", result)

    def message(self, text: str) -> None:
        self._each("message", text)

    def close(self) -> None:
        self._each("close")


class JsonReporter(Reporter):
    """One JSON object per line: ``{"time": unix_s, "event": ..., ...}``."""

    def __init__(self, stream: IO[str] | None = None, path: Path | None = None):
        self._path = path
        self._stream = stream if stream is not None else (open(path, "a") if path else sys.stdout)  # noqa: SIM115

    def _emit(self, event: str, **fields: Any) -> None:
        self._stream.write(json.dumps({"time": round(time.time(), 3), "event": event, **fields}, default=str) + "\n")
        self._stream.flush()

    def run_started(self, graph: JobGraph, status: dict[str, str]) -> None:
        cached = sorted(n for n, s in status.items() if s == "cached")
        self._emit("run_started", jobs=len(graph), cached=len(cached), stages=graph.stages())

    def job_started(self, name: str, stage: str) -> None:
        self._emit("job_started", job=name, stage=stage)

    def job_finished(self, name: str, stage: str, record: dict[str, Any]) -> None:
        self._emit("job_finished", job=name, stage=stage, key=record.get("key"),
                   duration_s=round(record.get("duration_s", 0.0), 3), host=record.get("host"))

    def job_failed(self, name: str, stage: str, error: Exception) -> None:
        self._emit("job_failed", job=name, stage=stage, error=str(error))

    def stage_finished(self, stage: str, timing: dict[str, Any]) -> None:
        self._emit("stage_finished", stage=stage, **{k: round(v, 3) if isinstance(v, float) else v
                                                   for k, v in timing.items()})

    def run_finished(self, result: RunResult) -> None:
        counts = {s: sum(v == s for v in result.status.values()) for s in ("run", "cached", "failed", "skipped")}
        self._emit("run_finished", ok=result.ok, wall_s=round(result.finished - result.started, 3), **counts)

    def message(self, text: str) -> None:
        self._emit("message", text=text)

    def close(self) -> None:
        if self._path is not None:
            self._stream.close()


class QuietReporter(Reporter):
    """Prints only failures (to stderr)."""

    def job_failed(self, name: str, stage: str, error: Exception) -> None:
        print(f"FAILED {error}", file=sys.stderr)


class RichReporter(Reporter):
    """The interactive display: an overall bar over all jobs and one row per stage, on stderr."""

    def __init__(self) -> None:
        from rich.console import Console

        self.console = Console(stderr=True)
        self._progress = None
        self._rows: dict[str, Any] = {}
        self._running: dict[str, list[str]] = {}

    def run_started(self, graph: JobGraph, status: dict[str, str]) -> None:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self._progress = Progress(TextColumn("{task.description:<22}"), BarColumn(), MofNCompleteColumn(),
                                  TimeElapsedColumn(), TextColumn("{task.fields[note]}"),
                                  console=self.console, transient=False)
        cached = sum(1 for s in status.values() if s == "cached")
        self._overall = self._progress.add_task("all jobs", total=len(graph), completed=cached,
                                                note=f"{cached} cached" if cached else "")
        for stage in graph.stages():
            names = [n for n in graph.order if graph.jobs[n].stage == stage]
            done = sum(1 for n in names if status.get(n) == "cached")
            self._rows[stage] = self._progress.add_task(f"  {stage}", total=len(names), completed=done,
                                                        note="", start=False)
        self._progress.start()

    def _set_running(self, name: str, stage: str, running: bool) -> None:
        names = self._running.setdefault(stage, [])
        if running:
            names.append(name)
        elif name in names:
            names.remove(name)
        total = sum(len(v) for v in self._running.values())
        self._progress.update(self._overall, note=f"{total} running" if total else "")
        shown = names[-1] + (f" (+{len(names) - 1})" if len(names) > 1 else "") if names else ""
        self._progress.update(self._rows[stage], note=shown)

    def job_started(self, name: str, stage: str) -> None:
        self._progress.start_task(self._rows[stage])
        self._set_running(name, stage, True)

    def job_finished(self, name: str, stage: str, record: dict[str, Any]) -> None:
        self._set_running(name, stage, False)
        self._progress.advance(self._rows[stage])
        self._progress.advance(self._overall)

    def job_failed(self, name: str, stage: str, error: Exception) -> None:
        self._set_running(name, stage, False)
        self._progress.advance(self._overall)
        self.console.print(f"[red]FAILED[/red] {error}")

    def stage_finished(self, stage: str, timing: dict[str, Any]) -> None:
        row = self._rows[stage]
        self._progress.update(row, note="done")
        self._progress.stop_task(row)
        failed = f", {timing['failed']} failed" if timing["failed"] else ""
        self.console.print(f"[dim]{time.strftime('%H:%M:%S')}[/dim] stage {stage}: {timing['run']} run, "
                           f"{timing['cached']} cached{failed}, wall {timing['wall_s']:.1f} s, "
                           f"task time {timing['task_s']:.1f} s")

    def message(self, text: str) -> None:
        self.console.print(text)

    def close(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None


def make_reporter(run_dir: Path, quiet: bool = False, json_log: bool = False) -> Reporter:
    """The console reporter the flags ask for, plus the run directory's ``logs/events.jsonl``."""
    claim_run_dir(Path(run_dir))  # refuses (NotARunDir) a folder that is not a run before writing into it
    (Path(run_dir) / "logs").mkdir(parents=True, exist_ok=True)
    events = JsonReporter(path=Path(run_dir) / "logs" / "events.jsonl")
    if json_log:
        console: Reporter = JsonReporter(stream=sys.stdout)
    elif quiet:
        console = QuietReporter()
    else:
        console = RichReporter()
    return MultiReporter([events, console])
