"""The reproduce graph's shape and the adapters' pure helpers."""

from __future__ import annotations

from aquajepa.pipeline.config import load_preset
from aquajepa.pipeline.graph import JobGraph
from aquajepa.pipeline.stages import build_jobs


def test_graph_shape_follows_the_preset():
    preset = load_preset("smoke", ["train.seeds=[11, 22]", "closed_loop.ensemble.seeds=[11, 22]",
                                   "closed_loop.seedwise.seeds=[11, 22]", "closed_loop.scenario_shards=2"])
    graph = JobGraph(build_jobs(preset))
    jobs = graph.jobs
    assert sorted(n for n in jobs if n.startswith("train/")) == sorted(
        f"train/{m}/seed{s}" for m in preset.train.methods for s in (11, 22))
    # Ensemble: one job per controller and shard with every member seed; seed-wise: one per seed.
    base = jobs["closed_loop/ensemble/aquajepa_base/shard1of2"]
    assert set(base.deps.values()) == {"train/aquajepa_base/seed11", "train/aquajepa_base/seed22"}
    assert base.params["seeds"] == [11, 22] and base.params["shard"] == 1 and base.params["shards"] == 2
    seedwise = jobs["closed_loop/seedwise/supervised_nodrop/seed22/shard0of2"]
    assert list(seedwise.deps.values()) == ["train/supervised_nodrop/seed22"]
    assert jobs["closed_loop/ensemble/reactive/shard0of2"].deps == {}
    merged = jobs["closed_loop/seedwise"]
    assert len(merged.deps) == 2 * 2 * 2 and merged.views == {"closed_loop/seedwise.parquet": "seedwise.parquet"}
    assert set(jobs["report"].deps) == {"prediction", "ensemble", "seedwise", "calibration"}
    assert jobs["report"].params["bootstrap_draws"] == preset.report.bootstrap_draws
    # Training starts before everything that waits for it; the data before all.
    order = graph.launch_order()
    assert order[0] == "collect" and all(n.startswith("train/") for n in order[1:7])


def test_disabled_parts_leave_the_graph():
    graph = JobGraph(build_jobs(load_preset("smoke", ["prediction.enabled=false",
                                                      "closed_loop.seedwise.enabled=false"])))
    assert not any(n.startswith(("prediction", "closed_loop/seedwise")) for n in graph.jobs)
    assert set(graph.jobs["report"].deps) == {"ensemble", "calibration"}
    graph = JobGraph(build_jobs(load_preset("smoke", ["closed_loop.calibration.enabled=false"])))
    assert not any(n.startswith("closed_loop/calibration") for n in graph.jobs)
    assert "calibration" not in graph.jobs["report"].deps


def test_the_calibration_study_is_a_study_of_its_own_without_training():
    preset = load_preset("smoke", ["closed_loop.calibration.controllers=[blind, reactive, oracle]",
                                   "closed_loop.scenario_shards=2"])
    jobs = JobGraph(build_jobs(preset)).jobs
    names = sorted(n for n in jobs if n.startswith("closed_loop/calibration/"))
    assert names == [f"closed_loop/calibration/{c}/shard{i}of2" for c in ("blind", "oracle", "reactive")
                     for i in range(2)]
    oracle = jobs["closed_loop/calibration/oracle/shard1of2"]
    assert oracle.deps == {} and oracle.params["study"] == "calibration" and oracle.params["seeds"] == []
    assert oracle.params["layouts"] == preset.closed_loop.layouts and oracle.priority == 1
    merged = jobs["closed_loop/calibration"]
    assert len(merged.deps) == 6 and merged.views == {"closed_loop/calibration.parquet": "calibration.parquet"}
    assert merged.func.endswith(":merge_tables")  # no trajectory overviews: not the paper's pictures
    assert jobs["report"].deps["calibration"] == "closed_loop/calibration"
    # The ensemble study's reactive controller is unchanged by the calibration study's.
    assert jobs["closed_loop/ensemble/reactive/shard0of2"].params["study"] == "ensemble"


def test_scenario_shards_change_the_tasks_not_the_results(tmp_path):
    import sys
    from pathlib import Path

    import pandas as pd

    from aquajepa.pipeline.commands import run_pipeline

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import pipeline_fake_stages as fake

    tables = {}
    for shards in (1, 3):
        preset = load_preset("smoke", [f"closed_loop.scenario_shards={shards}", "closed_loop.replicates=2"])
        outcome = run_pipeline(preset, tmp_path / f"s{shards}", workers=2, functions=fake.FUNCTIONS)
        assert outcome.result.ok
        assert sum(n.startswith("closed_loop/ensemble/aquajepa_base") for n in outcome.graph.jobs) == shards
        frame = pd.read_parquet(outcome.run_dir / "closed_loop" / "ensemble.parquet").drop(columns="wall_time")
        tables[shards] = frame.sort_values(["method", "scenario_id"]).reset_index(drop=True)
    assert len(tables[1]) == 3 * 8 and tables[1].equals(tables[3])
