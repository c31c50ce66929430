"""The same graph on a local Ray instance: identical artifacts to the process pool, resource requests."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

ray = pytest.importorskip("ray")

from aquajepa.pipeline.commands import run_pipeline  # noqa: E402
from aquajepa.pipeline.config import load_preset  # noqa: E402
from aquajepa.pipeline.executors import RayExecutor, run_graph  # noqa: E402
from aquajepa.pipeline.graph import Job, JobFailed, JobGraph, Resources  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import pipeline_fake_stages as fake  # noqa: E402

FAKE = "pipeline_fake_stages"


@pytest.fixture(scope="module")
def ray_session():
    """One local Ray for the whole module (starting one costs about 10 s)."""
    python_path = os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": python_path}})
    yield
    ray.shutdown()


def test_ray_and_process_pool_give_identical_artifacts(tmp_path, ray_session):
    preset = load_preset("smoke", ["train.epochs=2", "closed_loop.scenario_shards=2"])
    on_ray = run_pipeline(preset, tmp_path / "ray", executor="ray", functions=fake.FUNCTIONS)
    local = run_pipeline(preset, tmp_path / "local", executor="local", workers=2, functions=fake.FUNCTIONS)
    assert on_ray.result.ok, on_ray.result.failures
    assert local.result.ok, local.result.failures
    assert on_ray.graph.keys == local.graph.keys
    digest = fake.artifact_digest(on_ray.run_dir)
    assert digest and digest == fake.artifact_digest(local.run_dir)
    assert any("shard1of2" in name for name in on_ray.graph.jobs)
    # Rerunning on Ray after the local run skips everything there too.
    again = run_pipeline(preset, tmp_path / "ray", executor="ray", functions=fake.FUNCTIONS)
    assert set(again.result.status.values()) == {"cached"}


def test_ray_tasks_get_their_resource_requests_and_failures_name_the_job(tmp_path, ray_session):
    graph = JobGraph([
        Job(name="probe", stage="s", func=f"{FAKE}:resources_probe", resources=Resources(cpus=2, gpus=0)),
        Job(name="bad", stage="s", func=f"{FAKE}:fail", params={"what": "ray"}),
    ])
    executor = RayExecutor()
    result = run_graph(graph, tmp_path / "run", executor)
    executor.close()
    summary = result.records["probe"]["summary"]
    assert summary["ray"] == {"CPU": 2.0} and summary["omp"] == "2"
    assert result.status["bad"] == "failed"
    assert isinstance(result.failures[0], JobFailed) and result.failures[0].name == "bad"
    assert "deliberate failure in ray" in str(result.failures[0])
    assert ray.is_initialized(), "an executor that found a Ray session leaves it open"
