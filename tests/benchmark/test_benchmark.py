"""The study runner end to end on tiny untrained checkpoints: rows, pairing, resume, bad input, plot."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from aquajepa.benchmark.plots import plot_scenario, record_episode_video
from aquajepa.benchmark.runner import run_study
from aquajepa.benchmark.shards import RECORD_COLUMNS, load_trajectory
from aquajepa.benchmark.studies import NON_LEARNED, STUDIES, study_size
from aquajepa.cli import app
from aquajepa.models.registry import get
from aquajepa.models.world_model import WorldModel
from aquajepa.sim import factorial_scenarios
from aquajepa.train.checkpoint import save_checkpoint

IMAGE = (32, 40)
SEEDS = (11,)


def save_untrained(root, method, seed, drop_prefix=None):
    torch.manual_seed(seed)
    model = WorldModel(get(method), IMAGE, torch.zeros(15), torch.ones(15), seed=seed)
    state = None
    if drop_prefix is not None:
        state = {k: v for k, v in model.state_dict().items() if not k.startswith(drop_prefix)}
    return save_checkpoint(model, root / method / f"seed{seed}", {"note": "untrained test model"},
                           state_dict=state)


@pytest.fixture(scope="module")
def models_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("models")
    for method in {m for study in STUDIES.values() for m in study if m not in NON_LEARNED}:
        for seed in SEEDS:
            save_untrained(root, method, seed)
    return root


@pytest.fixture(scope="module")
def short_scenarios():
    chosen = [s for s in factorial_scenarios(1) if s.jerlov == 0.10 and s.layout != "north_slalom"][:2]
    return [replace(s, duration=2.0, dvl_loss_windows=((0.5, 1.0),)) for s in chosen]


def test_ensemble_study_rows_pairing_and_resume(models_dir, short_scenarios, tmp_path):
    out = tmp_path / "ens"
    first = run_study(models_dir, "ensemble", out, scenarios=short_scenarios, methods=["reactive", "state_only"],
                      seeds=SEEDS, progress=False)
    assert len(first) == 4
    reactive_shard = out / "shards" / "reactive" / "seed-1" / "open_arc__j0.10__nominal__r0.parquet"
    stamp = reactive_shard.stat().st_mtime_ns
    table = run_study(models_dir, "ensemble", out, scenarios=short_scenarios, seeds=SEEDS, progress=False)
    assert reactive_shard.stat().st_mtime_ns == stamp  # finished shards are not rerun
    assert list(table.columns) == list(RECORD_COLUMNS)
    assert len(table) == 6 * 2 and not table.duplicated(["method", "seed", "scenario_id"]).any()
    assert set(table["method"]) == set(STUDIES["ensemble"])
    assert (table["seed"] == -1).all() and (table["study"] == "ensemble").all()
    row = table[(table.method == "aquajepa_base") & (table.scenario_id == short_scenarios[1].scenario_id)].iloc[0]
    assert row["regime"] == short_scenarios[1].scenario_id.split("/")[2]
    assert row["cell"] == short_scenarios[1].scenario_id.rsplit("/", 1)[0] and row["replicate"] == 0
    assert row["jerlov"] == 0.10 and row["layout"] == short_scenarios[1].layout
    assert row["success"] == (row["final_error"] <= 1.0) and row["wall_time"] > 0
    stored = pd.read_parquet(out / "episodes.parquet")
    pd.testing.assert_frame_equal(stored, table)
    # Pairing: every controller starts from identical observations and the same world.
    for scenario in short_scenarios:
        trajectories = [load_trajectory(out, m, -1, scenario.scenario_id) for m in STUDIES["ensemble"]]
        digests = {str(t["initial_observation_digest"]) for t in trajectories}
        worlds = {str(t["scenario_json"]) for t in trajectories}
        starts = np.stack([t["position"][0] for t in trajectories])
        assert len(digests) == 1 and len(worlds) == 1
        assert np.array_equal(starts, np.repeat(starts[:1], len(starts), axis=0))
        assert json.loads(worlds.pop())["scenario_id"] == scenario.scenario_id
    # A second full rerun changes nothing.
    again = run_study(models_dir, "ensemble", out, scenarios=short_scenarios, seeds=SEEDS, progress=False)
    pd.testing.assert_frame_equal(again, table)
    picture = plot_scenario(out, short_scenarios[0].scenario_id, tmp_path / "paths.png")
    assert picture.stat().st_size > 10_000


def test_resume_after_a_partial_controller_run(models_dir, short_scenarios, tmp_path):
    out = tmp_path / "seedwise"
    run_study(models_dir, "seedwise", out, scenarios=short_scenarios, methods=["state_only"], seeds=SEEDS,
              progress=False)
    done = out / "shards" / "state_only" / "seed11"
    victim = done / "open_arc__j0.10__nominal__r0.parquet"
    kept = sorted(done.glob("*.parquet"))
    assert len(kept) == 2
    victim.unlink()  # as if killed before this shard was written
    other = next(p for p in kept if p != victim)
    stamp = other.stat().st_mtime_ns
    table = run_study(models_dir, "seedwise", out, scenarios=short_scenarios, methods=["state_only"], seeds=SEEDS,
                      progress=False)
    assert victim.is_file() and other.stat().st_mtime_ns == stamp
    assert len(table) == 2 and (table["seed"] == 11).all()
    assert not list(out.rglob("*.tmp"))
    # The resumed study equals an uninterrupted one (the lost episode's whole batch is rerun).
    fresh = run_study(models_dir, "seedwise", tmp_path / "fresh", scenarios=short_scenarios, methods=["state_only"],
                      seeds=SEEDS, progress=False)
    pd.testing.assert_frame_equal(table.drop(columns="wall_time"), fresh.drop(columns="wall_time"))


def test_bad_inputs_write_nothing(models_dir, short_scenarios, tmp_path):
    out = tmp_path / "never"
    with pytest.raises(ValueError, match="unknown study"):
        run_study(models_dir, "weekly", out, scenarios=short_scenarios, progress=False)
    with pytest.raises(ValueError, match="does not exist"):
        run_study(tmp_path / "nowhere", "ensemble", out, scenarios=short_scenarios, progress=False)
    broken = tmp_path / "broken"
    for method in STUDIES["ensemble"][1:]:
        save_untrained(broken, method, 11, drop_prefix="velocity_head" if method == "supervised" else None)
    with pytest.raises(ValueError, match=r"supervised/seed11.*cannot drive the planner"):
        run_study(broken, "ensemble", out, scenarios=short_scenarios, seeds=SEEDS, progress=False)
    with pytest.raises(ValueError, match="missing checkpoint"):
        run_study(broken, "ensemble", out, scenarios=short_scenarios, seeds=(11, 22), progress=False)
    with pytest.raises(ValueError, match="not in the 'seedwise' study"):
        run_study(models_dir, "seedwise", out, scenarios=short_scenarios, methods=["reactive"], seeds=SEEDS,
                  progress=False)
    assert not out.exists()
    runner = CliRunner()
    result = runner.invoke(app, ["benchmark", "--models", str(models_dir), "--study", "weekly", "--out", str(out)])
    assert result.exit_code == 2 and "unknown study" in result.output
    result = runner.invoke(app, ["benchmark", "--models", str(tmp_path / "nowhere"), "--study", "ensemble",
                                 "--out", str(out)])
    assert result.exit_code == 2 and "does not exist" in result.output
    result = runner.invoke(app, ["benchmark", "--models", str(models_dir), "--study", "ensemble", "--out", str(out),
                                 "--image-size", "big"])
    assert result.exit_code == 2 and "HxW" in result.output
    assert not out.exists()


def test_conflicting_out_dir_is_refused(models_dir, short_scenarios, tmp_path):
    out = tmp_path / "r"
    run_study(models_dir, "ensemble", out, scenarios=short_scenarios[:1], methods=["reactive"], seeds=SEEDS,
              progress=False)
    before = sorted(p.name for p in out.rglob("*"))
    with pytest.raises(ValueError, match="different run"):
        run_study(models_dir, "ensemble", out, scenarios=short_scenarios, methods=["reactive"], seeds=SEEDS,
                  progress=False)
    assert sorted(p.name for p in out.rglob("*")) == before


def test_results_of_other_checkpoints_are_not_mixed(models_dir, short_scenarios, tmp_path):
    out = tmp_path / "mix"
    run_study(models_dir, "seedwise", out, scenarios=short_scenarios[:1], methods=["state_only"], seeds=SEEDS,
              progress=False)
    retrained = tmp_path / "retrained"
    save_untrained(retrained, "state_only", 11)
    (retrained / "state_only" / "seed11" / "metrics.json").write_text('{"note": "another training"}')
    with pytest.raises(ValueError, match="other state_only/seed11 checkpoints"):
        run_study(retrained, "seedwise", out, scenarios=short_scenarios[:1], methods=["state_only"], seeds=SEEDS,
                  progress=False)


def test_study_sizes():
    assert study_size("ensemble") == 720 and study_size("seedwise") == 2160 and study_size("calibration") == 360


def test_killed_run_restarts_where_it_stopped(models_dir, short_scenarios, tmp_path, monkeypatch):
    from aquajepa.benchmark import shards, workers

    out = tmp_path / "killed"
    real_write = shards.ShardStore.write
    calls = []

    def dying_write(self, spec, row, trajectory):
        calls.append(row["scenario_id"])
        if len(calls) == 2:
            raise KeyboardInterrupt  # killed while finishing the second episode
        real_write(self, spec, row, trajectory)

    monkeypatch.setattr(shards.ShardStore, "write", dying_write)
    with pytest.raises(KeyboardInterrupt):
        run_study(models_dir, "ensemble", out, scenarios=short_scenarios, methods=["reactive"], seeds=SEEDS,
                  batch_size=1, progress=False)
    monkeypatch.setattr(shards.ShardStore, "write", real_write)
    shards = sorted((out / "shards" / "reactive" / "seed-1").glob("*.parquet"))
    assert [p.name for p in shards] == [calls[0].replace("/", "__") + ".parquet"]
    assert not (out / "episodes.parquet").exists()
    stamp = shards[0].stat().st_mtime_ns
    ran = []
    original = workers.run_episodes
    monkeypatch.setattr(workers, "run_episodes",
                        lambda c, batch, *a, **k: ran.extend(s.scenario_id for s in batch) or original(c, batch, *a, **k))
    table = run_study(models_dir, "ensemble", out, scenarios=short_scenarios, methods=["reactive"], seeds=SEEDS,
                      batch_size=1, progress=False)
    assert ran == [calls[1]] and shards[0].stat().st_mtime_ns == stamp
    assert sorted(table["scenario_id"]) == sorted(s.scenario_id for s in short_scenarios)


def test_episode_video_of_the_reactive_controller(short_scenarios, tmp_path):
    from PIL import Image

    path = record_episode_video(None, "ensemble", "reactive", short_scenarios[0], tmp_path / "episode.gif",
                                image_size=IMAGE)
    with Image.open(path) as gif:
        assert gif.n_frames == 4  # replans at 0, 0.5, 1.0, 1.5 s
    with pytest.raises(ValueError, match="no controller"):
        record_episode_video(None, "ensemble", "reactive", short_scenarios[0], tmp_path / "x.gif", seed=11)
    with pytest.raises(ValueError, match="gif"):
        record_episode_video(None, "ensemble", "reactive", short_scenarios[0], tmp_path / "x.mp4", image_size=IMAGE)


def test_parallel_workers_give_the_serial_rows(models_dir, short_scenarios, tmp_path):
    methods = ["reactive", "state_only", "aquajepa_base"]
    serial = run_study(models_dir, "ensemble", tmp_path / "serial", scenarios=short_scenarios, methods=methods,
                       seeds=SEEDS, progress=False, torch_threads=1)
    parallel = run_study(models_dir, "ensemble", tmp_path / "parallel", scenarios=short_scenarios, methods=methods,
                         seeds=SEEDS, progress=False, torch_threads=1, workers=2)
    assert len(parallel) == 6 and set(parallel["method"]) == set(methods)
    pd.testing.assert_frame_equal(serial.drop(columns="wall_time"), parallel.drop(columns="wall_time"))
    for method in methods:
        for s in short_scenarios:
            a = load_trajectory(tmp_path / "serial", method, -1, s.scenario_id)
            b = load_trajectory(tmp_path / "parallel", method, -1, s.scenario_id)
            assert np.array_equal(a["commands"], b["commands"]) and np.array_equal(a["position"], b["position"])
    with pytest.raises(ValueError, match="workers"):
        run_study(models_dir, "ensemble", tmp_path / "bad", scenarios=short_scenarios, methods=methods,
                  seeds=SEEDS, progress=False, workers=0)
    assert not (tmp_path / "bad").exists()


def test_image_free_controller_skips_rendering_without_changing_its_episodes(models_dir, short_scenarios):
    from aquajepa.benchmark.studies import ControllerSpec
    from aquajepa.benchmark.workers import build_controller
    from aquajepa.control.candidates import PrimitiveBasis
    from aquajepa.control.rollout import load_checked_model, run_episodes
    from aquajepa.sim import BatchedUnderwaterEnv, SensorConfig

    spec = ControllerSpec("state_only", 11, (models_dir / "state_only" / "seed11",))
    models = {c: load_checked_model(c, spec.method) for c in spec.checkpoints}
    basis = PrimitiveBasis.from_allocation()
    sensors = SensorConfig(image_height=IMAGE[0], image_width=IMAGE[1])
    controller = build_controller(spec, models, basis)
    assert not controller.needs_images
    rendered = []

    class CountingEnv(BatchedUnderwaterEnv):
        def step(self, actions, observe=True):
            rendered.append(observe)
            return super().step(actions, observe=observe)

    lean = run_episodes(controller, short_scenarios, sensors, env_factory=CountingEnv, skip_unused_images=True)
    assert len(rendered) == 20 and not any(rendered)
    full = run_episodes(controller, short_scenarios, sensors, env_factory=CountingEnv)
    assert sum(rendered) == 3  # after steps 5, 10, 15 of 20
    for a, b in zip(lean, full, strict=True):
        assert a.metrics | {"wall_time": 0} == b.metrics | {"wall_time": 0}
        for key in ("commands", "position", "chosen_candidate", "initial_observation_digest"):
            assert np.array_equal(a.trajectory[key], b.trajectory[key]), key
    image_model = build_controller(ControllerSpec("aquajepa_base", 11, (models_dir / "aquajepa_base" / "seed11",)),
                                   {models_dir / "aquajepa_base" / "seed11": load_checked_model(
                                       models_dir / "aquajepa_base" / "seed11", "aquajepa_base")}, basis)
    assert image_model.needs_images


def test_the_execution_option_reaches_every_planner_and_the_study_manifest(tmp_path):
    import json

    from aquajepa.benchmark import runner, workers
    from aquajepa.benchmark.studies import ControllerSpec
    from aquajepa.control.candidates import PrimitiveBasis

    model = WorldModel(get("state_only"), (16, 24), torch.zeros(15), torch.ones(15), seed=1)
    built = workers.build_controller(ControllerSpec("state_only", -1, (tmp_path,), execution="first"),
                                     {tmp_path: model}, PrimitiveBasis.from_allocation())
    assert built.planner.execution == "first"
    with pytest.raises(ValueError, match="execution must be one of sequence, first"):
        runner.run_study(None, "ensemble", tmp_path / "x", methods=["reactive"], execution="last")
    assert not (tmp_path / "x").exists()
    scenario = next(s for s in factorial_scenarios(1) if s.scenario_id == "open_arc/j0.10/nominal/r0")
    short = [replace(scenario, duration=0.5)]
    runner.run_study(None, "ensemble", tmp_path / "first", scenarios=short, methods=["reactive"],
                     image_size=(16, 24), progress=False, execution="first")
    assert json.loads((tmp_path / "first" / "study.json").read_text())["execution"] == "first"
    with pytest.raises(ValueError, match="holds a different run"):  # a resume never mixes the two
        runner.run_study(None, "ensemble", tmp_path / "first", scenarios=short, methods=["reactive"],
                         image_size=(16, 24), progress=False, execution="sequence")


TRACE_COLUMNS = ["time", "scenario_id", "controller", "replan", "chosen", "chosen_name",
                 "v_hat_x", "v_hat_y", "v_hat_z", "dvl_x", "dvl_y", "dvl_z", "dvl_valid",
                 "residual_x", "residual_y", "residual_z", "v_star_x", "v_star_y", "v_star_z",
                 "goal_x", "goal_y", "goal_z", "goal_distance", "cost_velocity", "cost_near", "cost_effort", "cost_smoothness",
                 "cost_uncertainty", "cost_total", "hold_index", "hold_name", "hold_cost_total"]


def test_trace_writes_one_parquet_per_planner_episode_with_a_row_per_replan(models_dir, short_scenarios, tmp_path):
    from aquajepa.benchmark.trace import load_trace
    from aquajepa.control.candidates import candidate_names

    # The reactive controller (no planner) gets no trace; state-only renders no images (a fast test).
    table = run_study(models_dir, "ensemble", tmp_path / "out", scenarios=short_scenarios,
                      methods=["reactive", "state_only"], seeds=SEEDS, progress=False, trace_dir=tmp_path / "trace")
    plain = run_study(models_dir, "ensemble", tmp_path / "plain", scenarios=short_scenarios, methods=["state_only"],
                      seeds=SEEDS, progress=False)
    pd.testing.assert_frame_equal(table[table.method == "state_only"].drop(columns="wall_time").reset_index(drop=True),
                                  plain.drop(columns="wall_time"))  # tracing changes no episode
    files = sorted(p.relative_to(tmp_path / "trace").as_posix() for p in (tmp_path / "trace").rglob("*.parquet"))
    assert files == sorted(f"state_only/seed-1/{s.scenario_id.replace('/', '__')}.parquet" for s in short_scenarios)
    assert (json.loads((tmp_path / "trace" / "trace.json").read_text())
            == json.loads((tmp_path / "out" / "study.json").read_text()))
    names = candidate_names()
    for scenario in short_scenarios:
        trace = load_trace(tmp_path / "trace", "state_only", -1, scenario.scenario_id)
        trajectory = load_trajectory(tmp_path / "out", "state_only", -1, scenario.scenario_id)
        assert list(trace.columns) == TRACE_COLUMNS
        assert trace["time"].tolist() == [0.0, 0.5, 1.0, 1.5]  # 2 s at 2 Hz
        assert (trace["scenario_id"] == scenario.scenario_id).all() and (trace["controller"] == "state_only").all()
        assert trace["chosen"].tolist() == trajectory["chosen_candidate"].tolist()
        assert trace["chosen_name"].tolist() == [names[i] for i in trace["chosen"]]
        assert trace["hold_name"].tolist() == [names[i] for i in trace["hold_index"]]
        # DVL lost from 0.5 s to 1.0 s: invalid at the 0.5 s replan, reported as zeros.
        assert trace["dvl_valid"].tolist() == [True, False, True, True]
        assert (trace.loc[1, ["dvl_x", "dvl_y", "dvl_z"]] == 0).all()
        terms = trace[["cost_velocity", "cost_near", "cost_effort", "cost_smoothness", "cost_uncertainty"]]
        np.testing.assert_allclose(terms.sum(axis=1), trace["cost_total"], rtol=1e-6)
        assert (trace["cost_total"] <= trace["hold_cost_total"]).all()  # the argmin over all vs constants only
        assert trace["residual_x"].iloc[0] == 0.0 and (trace["cost_uncertainty"] == 0).all()  # one member
        goal = trace[["goal_x", "goal_y", "goal_z"]].to_numpy()
        np.testing.assert_allclose(np.linalg.norm(goal, axis=1), trace["goal_distance"], rtol=1e-6)
        v_star = trace[["v_star_x", "v_star_y", "v_star_z"]].to_numpy()  # the goal direction, norm capped at 0.40
        np.testing.assert_allclose(v_star, goal * np.minimum(1.0, 0.40 / trace["goal_distance"].to_numpy())[:, None],
                                   atol=1e-6)
    with pytest.raises(ValueError, match="no trace for reactive"):
        load_trace(tmp_path / "trace", "reactive", -1, short_scenarios[0].scenario_id)


def test_a_traced_study_resumes_without_duplicates_and_a_finished_one_can_be_traced(models_dir, short_scenarios,
                                                                                     tmp_path):
    out, trace = tmp_path / "out", tmp_path / "trace"
    methods = ["state_only"]
    first = run_study(models_dir, "ensemble", out, scenarios=short_scenarios, methods=methods, seeds=SEEDS,
                      batch_size=1, progress=False)
    shards = sorted((out / "shards" / "state_only" / "seed-1").glob("*.parquet"))
    stamps = [p.stat().st_mtime_ns for p in shards]
    # A finished study given a trace directory reruns its planners' batches to trace them, shards untouched.
    again = run_study(models_dir, "ensemble", out, scenarios=short_scenarios, methods=methods, seeds=SEEDS,
                      batch_size=1, progress=False, trace_dir=trace)
    pd.testing.assert_frame_equal(first, again)
    assert [p.stat().st_mtime_ns for p in shards] == stamps
    traces = sorted((trace / "state_only" / "seed-1").glob("*.parquet"))
    assert len(traces) == 2
    # A kill that lost one trace: only its batch reruns; the other trace file is not rewritten.
    kept = traces[1].stat().st_mtime_ns
    lost = pd.read_parquet(traces[0])
    traces[0].unlink()
    run_study(models_dir, "ensemble", out, scenarios=short_scenarios, methods=methods, seeds=SEEDS, batch_size=1,
              progress=False, trace_dir=trace)
    assert traces[1].stat().st_mtime_ns == kept and [p.stat().st_mtime_ns for p in shards] == stamps
    pd.testing.assert_frame_equal(pd.read_parquet(traces[0]), lost)  # the rerun traced the same episode
    assert not list(trace.rglob("*.tmp")) and len(list(trace.rglob("*.parquet"))) == 2
    # A trace directory of another run is refused before anything is written.
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "trace.json").write_text(json.dumps({"study": "seedwise"}))
    with pytest.raises(ValueError, match="holds a different run.*--trace"):
        run_study(models_dir, "ensemble", tmp_path / "out2", scenarios=short_scenarios, methods=methods,
                  seeds=SEEDS, progress=False, trace_dir=tmp_path / "other")
    assert not (tmp_path / "out2").exists()


def test_traces_from_worker_processes_equal_the_serial_ones(models_dir, short_scenarios, tmp_path):
    methods = ["state_only"]
    for name, workers in (("serial", 1), ("parallel", 2)):
        run_study(models_dir, "ensemble", tmp_path / name, scenarios=short_scenarios, methods=methods, seeds=SEEDS,
                  batch_size=1, progress=False, torch_threads=1, workers=workers, trace_dir=tmp_path / f"{name}-trace")
    for scenario in short_scenarios:
        stem = scenario.scenario_id.replace("/", "__")
        serial = pd.read_parquet(tmp_path / "serial-trace" / "state_only" / "seed-1" / f"{stem}.parquet")
        parallel = pd.read_parquet(tmp_path / "parallel-trace" / "state_only" / "seed-1" / f"{stem}.parquet")
        pd.testing.assert_frame_equal(serial, parallel)


def test_benchmark_command_passes_trace_and_methods_and_refuses_bad_ones(tmp_path, monkeypatch):
    from aquajepa.benchmark import runner

    seen = {}

    def fake_run_study(models_dir, study, out_dir, **kwargs):
        seen.update(kwargs)
        return pd.DataFrame(columns=list(RECORD_COLUMNS))

    monkeypatch.setattr(runner, "run_study", fake_run_study)
    base = ["benchmark", "--models", str(tmp_path), "--study", "ensemble", "--out", str(tmp_path / "out"), "--no-progress"]
    result = CliRunner().invoke(app, [*base, "--methods", "reactive, state_only", "--trace", str(tmp_path / "t")])
    assert result.exit_code == 0, result.output
    assert seen["methods"] == ["reactive", "state_only"] and seen["trace_dir"] == tmp_path / "t"
    result = CliRunner().invoke(app, base)
    assert result.exit_code == 0 and seen["methods"] is None and seen["trace_dir"] is None
    (tmp_path / "afile").write_text("x")
    result = CliRunner().invoke(app, [*base, "--trace", str(tmp_path / "afile")])
    assert result.exit_code == 2 and "--trace" in result.output and "is a file" in result.output
    result = CliRunner().invoke(app, [*base, "--methods", " , "])
    assert result.exit_code == 2 and "--methods" in result.output
    monkeypatch.undo()
    result = CliRunner().invoke(app, [*base, "--methods", "nope"])
    assert result.exit_code == 2 and "not in the 'ensemble' study" in result.output
    assert not (tmp_path / "out").exists()
