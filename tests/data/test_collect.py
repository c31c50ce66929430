"""Collector: simulated episodes round-trip, injected faults are rejected without trace, kill + rerun."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from aquajepa.cli import app
from aquajepa.data.collect import CollectConfig, collect_one, episode_id, record_episode, training_scenario
from aquajepa.data.store import EpisodeStore, assign_splits

TINY = CollectConfig(episodes=4, duration=3.0, image_size=(32, 40), seed=7)


def test_collected_episode_round_trips_bit_identical(tmp_path):
    from aquajepa.sim import Scenario

    episode = record_episode(TINY, index=1)
    assert episode.num_ticks == 30 and episode.camera.shape == (30, 32, 40, 3)
    assert episode.sonar.shape[0] == 30 and episode.sonar.dtype == np.float32
    np.testing.assert_allclose(episode.time, 0.1 * np.arange(30), atol=1e-9)
    np.testing.assert_array_equal(episode.stamps["command"], episode.time)
    assert set(episode.privileged) == {"position", "quaternion", "velocity", "angular_velocity", "min_clearance",
                                       "collision"}
    assert episode.privileged["collision"].dtype == bool and (episode.privileged["min_clearance"] > 0).all()
    scenario = Scenario.from_dict(episode.attrs["scenario"])
    assert scenario.current_speed <= 0.12 and scenario.thruster_efficiency == (1.0,) * 8
    store = EpisodeStore.create(tmp_path / "s", TINY.to_dict(), {"train": [episode.episode_id]})
    store.write_episode(episode)
    back = store.read_episode(episode.episode_id)
    for name, array in episode.arrays().items():
        assert back.arrays()[name].tobytes() == np.ascontiguousarray(array).tobytes(), name
    assert Scenario.from_dict(back.attrs["scenario"]) == scenario
    # Same settings, same episode (seeded scenario, policy and sensor noise).
    again = record_episode(TINY, index=1)
    np.testing.assert_array_equal(again.commands, episode.commands)
    np.testing.assert_array_equal(again.camera, episode.camera)


def _faulty_env_factory(fault: str):
    from aquajepa.sim import UnderwaterEnv

    class FaultyEnv(UnderwaterEnv):
        def step(self, action, observe=True):
            obs, reward, terminated, truncated, info = super().step(action, observe)
            if self.step_index == 5:
                if fault == "nan":
                    obs["proprio"][2] = np.nan
                elif fault == "backwards":
                    info["stamps"] = {**info["stamps"], "imu": info["time"] - 0.3}
                elif fault == "drop":
                    del obs["camera"]
            return obs, reward, terminated, truncated, info

    return FaultyEnv


@pytest.mark.parametrize(("fault", "pattern"), [
    ("nan", r"non-finite value \(NaN/Inf\) in proprio at tick 5"),
    ("backwards", r"non-monotonic timestamp in imu at tick 5"),
    ("drop", r"missing camera sample at tick 5 \(t=0\.500 s\)"),
])
def test_injected_faults_reject_the_episode_without_trace(tmp_path, fault, pattern):
    config = CollectConfig(episodes=1, duration=1.0, image_size=(32, 40), max_attempts=2)
    store = EpisodeStore.create(tmp_path / "s", config.to_dict(), {"train": [episode_id(0)]})
    result = collect_one(str(store.path), config, 0, env_factory=_faulty_env_factory(fault))
    assert result["status"] == "failed"
    assert [r["attempt"] for r in result["rejections"]] == [0, 1]
    for rejection in result["rejections"]:
        assert rejection["episode_id"] == "ep-00000"
        assert re.search(pattern, rejection["reason"]), rejection["reason"]
    assert store.finished_ids() == []
    assert not store.staging_dir.exists() or not any(store.staging_dir.iterdir())


def test_training_scenarios_exclude_evaluation_dynamics():
    config = CollectConfig(episodes=40)
    scenarios = [training_scenario(config, i, 0) for i in range(40)]
    assert max(s.current_speed for s in scenarios) <= 0.12
    assert all(s.thruster_efficiency == (1.0,) * 8 for s in scenarios)
    assert len({s.layout for s in scenarios}) == 4
    assert len({s.jerlov for s in scenarios}) == 4
    assert len({s.seed for s in scenarios}) == 40


def _collect_cmd(out, episodes):
    return [sys.executable, "-c", "from aquajepa.cli import main; main()", "collect", "--episodes", str(episodes),
            "--duration", "3", "--image-size", "32x40", "--workers", "2", "--seed", "3", "--no-progress",
            "--out", str(out)]


def test_killed_collection_resumes_without_duplicates_or_partials(tmp_path):
    out, episodes = tmp_path / "corpus", 16
    proc = subprocess.Popen(_collect_cmd(out, episodes), start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    store = EpisodeStore(out)
    deadline = time.monotonic() + 120
    try:
        while len(store.finished_ids()) < 2:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "collector made no progress"
            time.sleep(0.01)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the collector and its spawned workers, all started here
        proc.wait()
    survivors = store.finished_ids()
    assert 2 <= len(survivors) < episodes, "the kill must interrupt the run"
    before = {eid: EpisodeStore.open(out).episode_attrs(eid)["checksums"] for eid in survivors}
    for eid in survivors:  # what is visible after the kill is complete and intact
        EpisodeStore.open(out).read_episode(eid)

    rerun = subprocess.run(_collect_cmd(out, episodes), capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    assert f"{len(survivors)} already present" in rerun.stdout
    store = EpisodeStore.open(out)
    ids = [episode_id(i) for i in range(episodes)]
    assert store.finished_ids() == ids
    assert sorted(store.manifest["episodes"]) == ids
    assert store.manifest["splits"] == assign_splits(ids, 3)
    assert {eid: store.episode_attrs(eid)["checksums"] for eid in survivors} == before  # not rewritten
    assert not store.staging_dir.exists()
    assert store.validate() == []


def test_collect_info_validate_cli(tmp_path):
    runner = CliRunner()
    out = tmp_path / "c"
    args = ["collect", "--episodes", "3", "--duration", "1", "--image-size", "32x40", "--workers", "1",
            "--no-progress", "--out", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "3 written, 0 already present, 0 failed" in result.output
    info = runner.invoke(app, ["data", "info", str(out), "--json"])
    assert info.exit_code == 0 and '"episodes": 1' in info.output
    assert runner.invoke(app, ["data", "validate", str(out)]).exit_code == 0
    changed = runner.invoke(app, [*args[:-2], "--seed", "1", "--out", str(out)])
    assert changed.exit_code != 0 and "config hash" in changed.output
    bad = runner.invoke(app, ["collect", "--episodes", "2", "--duration", "0.25", "--out", str(tmp_path / "x")])
    assert bad.exit_code != 0 and "multiple of 0.1" in bad.output


def test_collect_takes_sizes_from_a_preset_and_explicit_options_win(tmp_path):
    runner = CliRunner()
    out = tmp_path / "p"
    result = runner.invoke(app, ["collect", "--preset", "smoke", "--episodes", "3", "--duration", "0.5",
                                 "--workers", "1", "--no-progress", "--out", str(out)])
    assert result.exit_code == 0, result.output
    from aquajepa.data.store import EpisodeStore
    from aquajepa.pipeline.config import load_preset

    smoke = load_preset("smoke").data
    config = EpisodeStore(out).manifest["config"]
    assert config["episodes"] == 3 and config["duration"] == 0.5  # explicit options
    assert list(config["image_size"]) == list(smoke.image_size)  # from the preset
    unknown = runner.invoke(app, ["collect", "--preset", "nope", "--out", str(tmp_path / "n")])
    assert unknown.exit_code != 0 and "unknown preset 'nope'" in unknown.output
    assert not (tmp_path / "n").exists()
