"""The real smoke preset end to end through the CLI: report produced, rerun cached, Ray run identical."""

from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

# The stages the smoke run goes through, imported plainly: a broken import fails here, not as a skip.
import aquajepa.benchmark.runner  # noqa: F401
import aquajepa.data.collect  # noqa: F401
import aquajepa.evaluation.prediction  # noqa: F401
import aquajepa.evaluation.report  # noqa: F401
import aquajepa.train.trainer  # noqa: F401

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parents[1] / "scripts"))
import pipeline_fake_stages as fake  # noqa: E402
import smoke_digests  # noqa: E402

# The smoke preset's results by value (scripts/smoke_digests.py: decoded episode arrays, checkpoint
# tensors, training metrics, prediction metrics, closed-loop tables without wall times, every
# episode's trajectory, the overview scenes). First recorded from the code before the
# restructuring of issue 12 (main at 43d8bee), which the restructured package reproduced bit for
# bit (main at d15b440). A change that is meant to change numbers records new digests here
# (`python scripts/smoke_digests.py`) and says so in its commit: re-recorded after the planner's
# sequence execution (issue 14) and the benchmark's design and calibration (issue 13), which
# change every closed-loop number and, through the vehicle, the data. The calibration study
# (blind and oracle in the smoke preset) added its own two digests, recorded with the faster
# oracle; every other digest was unchanged by both. Re-recorded after the candidate amplitudes were
# stretched to the 0.45 limit (docs/planner.md "Amplitudes"): every closed-loop digest (and the
# overview scenes, which draw the trajectories) changed; data, weights, training and prediction did not.
RECORDED_FROM = "the planner's stretched amplitudes (issue 13)"
RECORDED_DIGESTS = {
    "closed_loop/calibration (1)": "e9f26bfb9075d3c7f3e679760a3a16086f1eb79fab3c5fa351ae8fb348a8415a",
    "closed_loop/ensemble (1)": "bd42e93580e8553c80c0ca2a5fd20aa28d489e72abe3297c4181cbffdeb7b8c8",
    "closed_loop/seedwise (1)": "dd898474ebbb5641b0b75b98013e7e5f126bfd6f19a37f1d5bb3e210fd9c24d5",
    "data (114)": "428de43e98e47c4c194427b1264807114101edb7ebbc33d186441cbab41c19f6",
    "episodes (20)": "12ab646f6ff76fa0e74c31061edb3576dc18d9c8d5a952f514607da2028888e9",
    "episodes/calibration (8)": "25dd4ad689c70f9649be9b5df15b4f57cc55d3d38fac94127abc29af572bd4a5",
    "overviews (2)": "1681251f75fc11447a7b1841999bfd1dfcfddf458d5796fc490ac789000a873f",
    "prediction (1)": "1a52c5617e8ef0bf106d17fa9e58a60501e4970b556a30909fc8c523eabc2e1e",
    "training (3)": "cb504edc8eff75cebbc2685dddebbf746cb5468271bd70afc2e2acd8a0163c4a",
    "weights (3)": "fc1decc9ac6366d37886047c0b3e0d4088a63bb3e704b982b58103a86e5f4228",
}


def results_digest(run: Path) -> dict[str, str]:
    """Hashes of the run's results by value: decoded episode arrays (compressed chunk bytes may differ
    between processes), checkpoints, metrics, tables without wall times. The report page is left out
    (its text names its run directory and generation time), and so is the trainer's resume state
    (``state.pt``, a pickle whose bytes are not canonical)."""
    import hashlib

    from aquajepa.data.store import EpisodeStore

    digest = {k: v for k, v in fake.artifact_digest(run, ("models", "prediction", "closed_loop")).items()
              if not k.endswith(".pt")}
    store = EpisodeStore.open(run / "data" / "store")
    for episode in store.episode_ids():
        names = sorted(store.episode_attrs(episode)["checksums"])
        for name, array in store.read_arrays(episode, names).items():
            digest[f"data/{episode}/{name}"] = hashlib.sha256(array.tobytes()).hexdigest()
    return digest


def _command(out: Path, *extra: str) -> list[str]:
    script = shutil.which("aquajepa", path=str(Path(sys.executable).parent))
    command = [script] if script else [sys.executable, "-c", "from aquajepa.cli import main; main()"]
    return [*command, "reproduce", "--preset", "smoke", "--out", str(out), "--workers", "2", *extra]


def _reproduce(out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(_command(out, *extra), capture_output=True, text=True, timeout=900)


def _keys(run: Path) -> dict[str, str]:
    return {name: job["key"] for name, job in json.loads((run / "manifest.json").read_text())["jobs"].items()}


@pytest.fixture(scope="module")
def local_run(tmp_path_factory) -> Path:
    """One uninterrupted smoke run on the process pool, shared by the tests below."""
    local = tmp_path_factory.mktemp("smoke") / "local"
    first = _reproduce(local, "--quiet")
    assert first.returncode == 0, first.stderr[-3000:]
    assert first.stdout.strip().splitlines()[-1] == str(local / "report" / "index.html")
    return local


@pytest.mark.slow
def test_smoke_preset_end_to_end_report_manifest_and_cached_rerun(local_run):
    index = local_run / "report" / "index.html"
    page = index.read_text()
    assert "<img" in page and "Section missing" not in page
    # The claims open the page (not estimable at one replicate per cell, yet rendered); provenance closes
    # it, folded, naming the run directory itself rather than the report job's staging copy.
    sections = re.findall(r'<section id="([^"]+)"', page)
    assert sections[0] == "claims" and sections[-1] == "run"
    assert all(f"<b>C{i}</b>" in page for i in range(1, 7)) and "not estimable" in page
    assert f"Run directory <code>{local_run.resolve()}</code>" in page and ".stage" not in page
    assert "running, report last: every job before the report finished" in page
    manifest = json.loads((local_run / "manifest.json").read_text())
    assert manifest["status"] == "complete"
    assert set(manifest["stages"]) == {"collect", "train", "prediction", "closed_loop", "report"}

    again = _reproduce(local_run, "--json-log")
    assert again.returncode == 0, again.stderr[-3000:]
    events = [json.loads(line) for line in again.stdout.splitlines()]
    finished = next(e for e in events if e["event"] == "run_finished")
    assert finished["run"] == 0 and finished["cached"] == len(manifest["jobs"])
    assert events[-1] == {"event": "report", "path": str(index)}


@pytest.mark.slow
def test_smoke_results_equal_the_recorded_digests(local_run):
    items = smoke_digests.detail_digests(local_run)
    assert {name.split("/")[0] for name in items} == {
        "data", "weights", "training", "prediction", "closed_loop", "episodes", "overviews"}
    assert smoke_digests.group_digests(items) == RECORDED_DIGESTS


@pytest.mark.slow
def test_smoke_on_ray_is_identical_to_the_process_pool(local_run, tmp_path):
    on_ray = tmp_path / "ray"
    ray_run = _reproduce(on_ray, "--executor", "ray", "--quiet")
    assert ray_run.returncode == 0, ray_run.stderr[-3000:]
    assert (on_ray / "report" / "index.html").is_file()
    # Equal keys: same configuration and same source code (guards against code edited mid-test).
    assert _keys(on_ray) == _keys(local_run)
    ours, theirs = results_digest(local_run), results_digest(on_ray)
    for prefix in ("data/", "models/", "prediction/", "closed_loop/"):
        assert any(k.startswith(prefix) for k in ours), prefix
    assert ours == theirs


def _kill_when_working(out: Path, keys: list[str]) -> None:
    """Start the real pipeline, SIGKILL it as soon as one of these jobs is part-way (its work directory
    holds files and its artifact is not published), and check that the kill interrupted one of them.
    Killing at once, not after a fixed sleep, keeps the test independent of how fast the jobs run."""

    def interrupted(k: str) -> bool:
        work = out / ".work" / k
        return work.is_dir() and not (out / "artifacts" / k).exists() and any(work.iterdir())

    driver = subprocess.Popen(_command(out, "--quiet"), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 300
        while not any(interrupted(k) for k in keys):
            assert driver.poll() is None, "the pipeline ended before the job to interrupt started"
            assert time.time() < deadline
            time.sleep(0.01)
        driver.send_signal(signal.SIGKILL)
        driver.wait(timeout=60)
    finally:
        if driver.poll() is None:
            driver.kill()
    assert any((out / ".work" / k).is_dir() and not (out / "artifacts" / k).exists() for k in keys)


@pytest.mark.slow
def test_real_pipeline_killed_in_training_and_in_the_benchmark_resumes_to_the_same_results(local_run, tmp_path):
    keys = _keys(local_run)
    out = tmp_path / "killed"
    _kill_when_working(out, [k for n, k in keys.items() if n.startswith("train/")])
    assert not (out / "report").exists()
    _kill_when_working(out, [k for n, k in keys.items() if n.startswith("closed_loop/") and "reactive" not in n])
    published = [a for a in (out / "artifacts").iterdir()]
    assert all((a / "_job.json").is_file() for a in published) and len(published) < len(keys)
    final = _reproduce(out, "--quiet")
    assert final.returncode == 0, final.stderr[-3000:]
    assert _keys(out) == keys
    assert sorted(a.name for a in (out / "artifacts").iterdir()) == sorted(keys.values())
    assert results_digest(out) == results_digest(local_run)
