"""The smoke graph with fake stages: kill-and-resume (real SIGKILL), determinism, manifest, logging."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from aquajepa.pipeline.commands import run_pipeline
from aquajepa.pipeline.config import load_preset
from aquajepa.pipeline.graph import RECORD_NAME
from aquajepa.pipeline.progress import JsonReporter, QuietReporter, RichReporter

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import pipeline_fake_stages as fake  # noqa: E402

OVERRIDES = ["train.epochs=3"]  # three resumable steps per training job, so a kill can land inside one


def _run(out: Path, overrides=OVERRIDES, workers: int = 2, reporter=None):
    preset = load_preset("smoke", overrides)
    return run_pipeline(preset, out, workers=workers, functions=fake.FUNCTIONS, reporter=reporter)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One uninterrupted run, shared by the tests that compare against it."""
    out = tmp_path_factory.mktemp("reference") / "run"
    outcome = _run(out)
    assert outcome.result.ok, outcome.result.failures
    return outcome


DRIVER = """
import sys
sys.path.insert(0, {here!r})
import pipeline_fake_stages as fake
from aquajepa.pipeline.commands import run_pipeline
from aquajepa.pipeline.config import load_preset
from aquajepa.pipeline.progress import make_reporter
out = {out!r}
run_pipeline(load_preset("smoke", {overrides!r}), out, workers=2, functions=fake.FUNCTIONS,
             reporter=make_reporter(out, quiet=True))
"""


def _wait_for_running(out: Path, keys: list[str], timeout: float = 60.0) -> None:
    """Until one of the jobs with these keys has done a step in its work directory."""
    deadline = time.time() + timeout
    while time.time() < deadline:
        if any((out / ".work" / key / "pids.txt").exists() for key in keys):
            return
        time.sleep(0.02)
    raise AssertionError(f"none of {len(keys)} jobs started within {timeout} s")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # A zombie is dead for our purpose (it can write nothing).
    with open(f"/proc/{pid}/stat") as handle:
        return handle.read().split(") ")[-1][0] != "Z"


@pytest.mark.parametrize("during, sig", [("train/", signal.SIGKILL), ("closed_loop/seedwise/", signal.SIGKILL),
                                         ("train/", signal.SIGTERM)])
def test_kill_then_rerun_matches_an_uninterrupted_run(tmp_path, reference, during, sig):
    out = tmp_path / "run"
    env = {**os.environ, "FAKE_STAGE_DELAY": "0.15"}
    driver = subprocess.Popen([sys.executable, "-c", DRIVER.format(here=str(HERE), out=str(out),
                                                                   overrides=OVERRIDES)], env=env)
    try:
        # The same preset and fake stages give the same keys as the reference run.
        _wait_for_running(out, [k for n, k in reference.graph.keys.items() if n.startswith(during)])
        time.sleep(0.1)  # let the stage write part of its output
        driver.send_signal(sig)
        code = driver.wait(timeout=30)
        # SIGKILL: the driver dies at once; SIGTERM: it stops its workers and exits with an error.
        assert code == -signal.SIGKILL if sig == signal.SIGKILL else code == 1
    finally:
        if driver.poll() is None:
            driver.kill()

    # The pool workers died with the driver (none keeps writing into a work directory).
    pids = {int(p) for f in out.rglob("pids.txt") for p in f.read_text().split()}
    assert pids, "the killed run had started workers"
    deadline = time.time() + 10
    while any(_alive(p) for p in pids) and time.time() < deadline:
        time.sleep(0.1)
    assert not any(_alive(p) for p in pids)

    # Whatever was published is whole; what was interrupted is only in .work.
    published = list((out / "artifacts").iterdir())
    assert all((a / RECORD_NAME).is_file() for a in published)
    interrupted = [w for w in (out / ".work").iterdir() if w.is_dir()]
    assert interrupted, "the kill landed while a job was running"
    assert len(published) < len(reference.graph)
    if sig == signal.SIGTERM:
        assert json.loads((out / "manifest.json").read_text())["status"] == "interrupted"

    resumed = _run(out)
    assert resumed.result.ok, resumed.result.failures
    statuses = set(resumed.result.status.values())
    assert statuses == {"cached", "run"}
    assert fake.artifact_digest(out) == fake.artifact_digest(reference.run_dir)
    # No duplicate or leftover: exactly one artifact per job, no work directory left.
    assert sorted(a.name for a in (out / "artifacts").iterdir()) == sorted(resumed.graph.keys.values())
    assert not [w for w in (out / ".work").iterdir() if w.is_dir()]


def test_same_seed_same_results_and_a_different_seed_differs(tmp_path, reference):
    again = _run(tmp_path / "again", workers=1)
    assert fake.artifact_digest(again.run_dir) == fake.artifact_digest(reference.run_dir)
    other = _run(tmp_path / "other", overrides=[*OVERRIDES, "data.seed=7"])
    assert fake.artifact_digest(other.run_dir) != fake.artifact_digest(reference.run_dir)


def test_manifest_records_config_hashes_versions_machine_seeds_and_timings(reference):
    manifest = json.loads(reference.manifest_path.read_text())
    preset = load_preset("smoke", OVERRIDES)
    assert manifest["status"] == "complete" and manifest["preset"] == "smoke"
    assert manifest["config"] == preset.model_dump(mode="json")
    assert len(manifest["config_hash"]) == 16
    assert {n: j["key"] for n, j in manifest["jobs"].items()} == reference.graph.keys
    assert all(j["status"] == "run" and j["duration_s"] >= 0 for j in manifest["jobs"].values())
    assert manifest["seeds"]["train"] == [11] and manifest["seeds"]["data"] == 0
    for package in ("python", "aquajepa", "numpy", "torch", "pydantic"):
        assert manifest["versions"][package]
    assert manifest["machine"]["cpu_count"] == os.cpu_count()
    assert set(manifest["stages"]) == {"collect", "train", "prediction", "closed_loop", "report"}
    train = manifest["stages"]["train"]
    assert train["jobs"] == train["run"] == 3 and train["wall_s"] > 0
    assert (reference.run_dir / "report" / "index.html").is_file()


def test_rerun_keeps_previous_manifest_and_reports_cached(reference):
    outcome = _run(reference.run_dir)
    assert set(outcome.result.status.values()) == {"cached"}
    archived = list((reference.run_dir / "logs").glob("manifest.*.json"))
    assert archived and json.loads(archived[0].read_text())["stages"]["train"]["run"] == 3
    current = json.loads(outcome.manifest_path.read_text())
    assert current["stages"]["train"]["cached"] == 3 and current["stages"]["train"]["task_s_all"] > 0


def test_json_log_quiet_and_rich_modes(tmp_path, capfd):
    stream = io.StringIO()
    outcome = _run(tmp_path / "json", reporter=JsonReporter(stream=stream))
    events = [json.loads(line) for line in stream.getvalue().splitlines()]
    kinds = [e["event"] for e in events]
    assert kinds[0] == "run_started" and kinds[-1] == "run_finished" and events[-1]["ok"] is True
    assert kinds.count("job_finished") == len(outcome.graph)
    finished = [e["stage"] for e in events if e["event"] == "stage_finished"]
    # prediction and closed_loop both wait only for train: either may finish first with 2 workers.
    assert finished[:2] == ["collect", "train"] and finished[-1] == "report"
    assert sorted(finished[2:4]) == ["closed_loop", "prediction"]
    assert all("wall_s" in e for e in events if e["event"] == "stage_finished")

    capfd.readouterr()
    _run(tmp_path / "quiet", reporter=QuietReporter())
    captured = capfd.readouterr()
    assert captured.out == "" and captured.err == ""

    from rich.console import Console

    rich = RichReporter()
    rich.console = Console(file=io.StringIO(), width=120, force_terminal=False)
    _run(tmp_path / "rich", reporter=rich)
    text = rich.console.file.getvalue()
    assert "all jobs" in text and "stage train: 3 run, 0 cached" in text
