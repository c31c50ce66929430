"""One writer per episode store (real processes), and presence = a complete episode, never a bare group."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
from typer.testing import CliRunner

from aquajepa.cli import app
from aquajepa.data.store import (
    LOCK_NAME,
    EpisodeReadError,
    EpisodeStore,
    IncompleteStoreError,
    StoreBusy,
)
from aquajepa.data.synthetic import synthetic_episode, synthetic_store
from aquajepa.data.windows import WindowDataset

CLI = [sys.executable, "-c", "from aquajepa.cli import main; main()"]
HOLD_LOCK = """
import sys, time
from aquajepa.data.store import EpisodeStore
store = EpisodeStore.create(sys.argv[1], {"k": 1}, {"train": ["a"]})
print("locked", flush=True)
time.sleep(120)
"""


def _collect_args(out, episodes: int, duration: str = "2") -> list[str]:
    return ["collect", "--episodes", str(episodes), "--duration", duration, "--image-size", "32x40",
            "--workers", "1", "--seed", "5", "--no-progress", "--out", str(out)]


def _strip_arrays(episode_dir) -> None:
    """What an older version's racing writers left: the group's zarr.json alone."""
    for entry in episode_dir.iterdir():
        if entry.name != "zarr.json":
            shutil.rmtree(entry) if entry.is_dir() else entry.unlink()


@pytest.fixture
def lock_holder(tmp_path):
    """Start a process that holds the writer lock of tmp_path/'held' (killed at the end)."""
    procs = []

    def start():
        proc = subprocess.Popen([sys.executable, "-c", HOLD_LOCK, str(tmp_path / "held")], stdout=subprocess.PIPE,
                                text=True)
        procs.append(proc)
        assert proc.stdout.readline().strip() == "locked"
        return proc

    yield start
    for proc in procs:
        proc.kill()
        proc.wait()


def test_second_collect_is_refused_while_the_first_writes(tmp_path):
    out = tmp_path / "corpus"
    first = subprocess.Popen([*CLI, *_collect_args(out, 20)], start_new_session=True,
                             stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not EpisodeStore(out).finished_ids():
            assert first.poll() is None, first.stderr.read().decode()
            assert time.monotonic() < deadline, "the first collector made no progress"
            time.sleep(0.05)
        second = subprocess.run([*CLI, *_collect_args(out, 20)], capture_output=True, text=True, timeout=120)
        assert first.poll() is None, "the first collector must still be writing when the second starts"
    finally:
        os.killpg(first.pid, signal.SIGKILL)  # a kill also releases the lock (checked below)
        first.wait()
    assert second.returncode == 3, second.stderr
    lines = second.stderr.strip().splitlines()
    assert len(lines) == 1 and str(out) in lines[0] and f"pid {first.pid}" in lines[0], second.stderr
    assert "Traceback" not in second.stderr
    store = EpisodeStore.open(out)
    assert store.broken_episodes() == {}  # the second writer touched nothing of the first's
    for eid in store.finished_ids():
        store.read_episode(eid)
    # The killed holder's lock is gone: a third writer resumes (and removes the killed one's staging).
    with EpisodeStore.create(out, store.manifest["config"], store.manifest["splits"]) as again:
        assert not again.staging_dir.exists()


def test_writer_lock_names_the_holder_and_is_released_on_kill(tmp_path, lock_holder):
    holder = lock_holder()
    with pytest.raises(StoreBusy, match=rf"held: being written by another process \(pid {holder.pid} on "):
        EpisodeStore.create(tmp_path / "held", {"k": 1}, {"train": ["a"]})
    holder.kill()
    holder.wait()
    with EpisodeStore.create(tmp_path / "held", {"k": 1}, {"train": ["a"]}) as store:
        store.write_episode(synthetic_episode("a"))
    assert (tmp_path / "held" / LOCK_NAME).is_file() and store.has_episode("a")


def test_bag_import_into_a_store_being_written_exits_3(tmp_path, lock_holder, bag_writer):
    holder = lock_holder()
    bag = tmp_path / "run1"
    bag_writer(bag, ros1=False, duration=1.0)
    result = CliRunner().invoke(app, ["data", "import-bag", str(bag), "--out", str(tmp_path / "held")])
    assert result.exit_code == 3, result.output
    assert f"pid {holder.pid}" in result.output and "held" in result.output
    assert EpisodeStore.open(tmp_path / "held").finished_ids() == []


def test_one_process_may_open_its_store_twice(tmp_path):
    with EpisodeStore.create(tmp_path / "s", {"k": 1}, {"train": ["a", "b"]}) as first:
        with EpisodeStore.create(tmp_path / "s", {"k": 1}, {"train": ["a", "b"]}) as second:
            second.write_episode(synthetic_episode("a"))
        first.write_episode(synthetic_episode("b"))
    assert first.finished_ids() == ["a", "b"]


def test_episode_without_its_arrays_is_not_present(tmp_path):
    store = synthetic_store(tmp_path / "s", num_episodes=5, num_ticks=12)
    victim = store.finished_ids()[2]
    split = store.split_of(victim)
    arrays = len(store.episode_attrs(victim)["checksums"])
    _strip_arrays(store.episodes_dir / victim)
    assert not store.has_episode(victim)
    assert victim not in store.finished_ids() and len(store.finished_ids()) == 4
    missing = f"arrays missing on disk: camera, sonar, proprio, mask and {arrays - 4} more"
    assert store.broken_episodes() == {victim: missing}
    assert store.validate() == [f"episode {victim!r} ({split}) is incomplete: {missing}; rerun the collect "
                                "(or import) with the same settings to rewrite it"]
    with pytest.raises(EpisodeReadError, match=rf"episode {victim!r} .* is incomplete"):
        store.read_episode(victim)
    with pytest.raises(IncompleteStoreError, match=rf"1 planned episode\(s\) missing or incomplete: {victim} "
                                                   rf"\({split}: arrays missing"):
        WindowDataset(store.path, "train", image_size=(32, 40))
    # Rewriting replaces the bare group (a complete episode of that id is still refused).
    store.write_episode(synthetic_episode(victim, 12, (32, 40), (24, 32), seed=2 * 100003, t0=200.0))
    assert store.has_episode(victim) and store.validate() == []
    with pytest.raises(FileExistsError, match="already stored"):
        store.write_episode(synthetic_episode(victim, 12, (32, 40), (24, 32)))


def test_a_group_with_one_array_missing_is_not_present(tmp_path):
    store = synthetic_store(tmp_path / "s", num_episodes=3, num_ticks=12)
    shutil.rmtree(store.episodes_dir / "syn-00001" / "stamps" / "imu")
    assert store.broken_episodes() == {"syn-00001": "arrays missing on disk: stamps/imu"}


def test_collect_rewrites_an_episode_left_incomplete(tmp_path):
    runner = CliRunner()
    out = tmp_path / "c"
    assert runner.invoke(app, _collect_args(out, 3, duration="1")).exit_code == 0
    store = EpisodeStore.open(out)
    kept = {eid: store.episode_attrs(eid)["checksums"] for eid in ("ep-00000", "ep-00002")}
    original = store.episode_attrs("ep-00001")["checksums"]
    _strip_arrays(out / "episodes" / "ep-00001")
    assert runner.invoke(app, ["data", "validate", str(out)]).exit_code != 0
    rerun = runner.invoke(app, _collect_args(out, 3, duration="1"))
    assert rerun.exit_code == 0, rerun.output
    assert "1 written, 2 already present" in rerun.output
    assert "ep-00001 was incomplete (arrays missing on disk: camera" in rerun.output
    assert "collected again" in rerun.output
    store = EpisodeStore.open(out)
    assert store.validate() == []
    assert store.episode_attrs("ep-00001")["checksums"] == original  # the same (seeded) episode again
    assert {eid: store.episode_attrs(eid)["checksums"] for eid in kept} == kept  # the others untouched


def test_train_refuses_a_store_lacking_planned_episodes(tmp_path):
    store = synthetic_store(tmp_path / "s", num_episodes=5, num_ticks=12)
    gone = store.manifest["splits"]["train"][1]
    shutil.rmtree(store.episodes_dir / gone)
    result = CliRunner().invoke(app, ["train", "--method", "state_only", "--data", str(store.path),
                                      "--out", str(tmp_path / "runs"), "--seed", "1", "--epochs", "1",
                                      "--image-size", "32x40", "--no-progress"])
    assert result.exit_code == 2, result.output
    assert f"{gone} (train: not stored)" in result.output and "Traceback" not in result.output
    assert not (tmp_path / "runs").exists()
