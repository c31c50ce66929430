"""The job graph: keys from config slices, atomic publication, skipping, failures, resources, views."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from aquajepa.pipeline.commands import RunDirBusy, prune_stale_views, run_dir_lock
from aquajepa.pipeline.config import load_preset
from aquajepa.pipeline.executors import LocalExecutor, run_graph
from aquajepa.pipeline.graph import (
    GraphError,
    Job,
    JobFailed,
    JobGraph,
    Resources,
    artifact_dir,
    artifact_exists,
    execute_job,
    job_spec,
)
from aquajepa.pipeline.stages import build_jobs

FAKE = "pipeline_fake_stages"


def _keys(*overrides: str) -> dict[str, str]:
    return JobGraph(build_jobs(load_preset("smoke", list(overrides)))).keys


def _changed(base: dict[str, str], other: dict[str, str]) -> set[str]:
    return {name for name in base if base[name] != other[name]}


def test_key_is_the_hash_of_the_config_slice_and_its_inputs():
    base = _keys()
    closed = _changed(base, _keys("closed_loop.replicates=2"))
    assert closed == {n for n in base if n.startswith("closed_loop")} | {"report"}
    epochs = _changed(base, _keys("train.epochs=2"))
    # Every trained model changes, and so does everything downstream of one, but not the
    # data or the reactive controller (which needs no model).
    assert "collect" not in epochs and "closed_loop/ensemble/reactive" not in epochs
    assert {n for n in base if n.startswith(("train/", "prediction/"))} <= epochs
    data = _changed(base, _keys("data.seed=1"))
    # Nor do the controllers without a model: the reactive one and the calibration study's.
    untrained = {"closed_loop/ensemble/reactive"} | {n for n in base if n.startswith("closed_loop/calibration")}
    assert len(untrained) == 4 and data == set(base) - untrained
    # Parallelism, resources and the preset's name do not change any result, so no key.
    assert _changed(base, _keys("data.resources.cpus=2", "train.resources.cpus=2", "closed_loop.resources.gpus=1",
                                "name=renamed")) == set()
    assert len(set(base.values())) == len(base)


def test_graph_rejects_duplicates_unknown_inputs_and_cycles():
    a = Job(name="a", stage="s", func=f"{FAKE}:echo", params={"x": 1})
    with pytest.raises(GraphError, match="duplicate job name 'a'"):
        JobGraph([a, a])
    with pytest.raises(GraphError, match="input 'x' names unknown job 'zz'"):
        JobGraph([Job(name="b", stage="s", func=f"{FAKE}:echo", deps={"x": "zz"})])
    with pytest.raises(GraphError, match="cycle"):
        JobGraph([Job(name="b", stage="s", func=f"{FAKE}:echo", deps={"x": "c"}),
                  Job(name="c", stage="s", func=f"{FAKE}:echo", deps={"x": "b"})])
    with pytest.raises(GraphError, match="identical"):
        JobGraph([a, Job(name="a2", stage="s", func=f"{FAKE}:echo", params={"x": 1})])


def _chain(tmp_path, ledger) -> JobGraph:
    return JobGraph([
        Job(name="first", stage="one", func=f"{FAKE}:echo", params={"v": 1, "ledger": str(ledger)},
            views={"out/first": "."}),
        Job(name="second", stage="two", func=f"{FAKE}:echo", params={"v": 2, "ledger": str(ledger)},
            deps={"up": "first"}, views={"out/second.json": "value.json"}),
    ])


def test_run_publishes_views_and_rerun_skips_everything(tmp_path):
    run, ledger = tmp_path / "run", tmp_path / "ledger.txt"
    graph = _chain(tmp_path, ledger)
    pool = LocalExecutor(workers=2)
    try:
        first = run_graph(graph, run, pool)
        again = run_graph(graph, run, pool)
    finally:
        pool.close()
    assert first.ok and set(first.status.values()) == {"run"}
    assert set(again.status.values()) == {"cached"}
    assert ledger.read_text().split() == ["first", "second"]  # each function ran exactly once
    second = json.loads((run / "out" / "second.json").read_text())
    assert second["inputs"]["up"]["params"]["v"] == 1  # the input artifact reached the dependent job
    assert (run / "out" / "first").resolve() == artifact_dir(run, graph.keys["first"]).resolve()
    record = json.loads((run / "out" / "first" / "_job.json").read_text())
    assert record["key"] == graph.keys["first"] and record["duration_s"] >= 0
    assert not any((run / ".work").glob("*/")), "no work directory is left after success"


def test_failure_publishes_nothing_and_stops_dependents(tmp_path):
    run = tmp_path / "run"
    graph = JobGraph([
        Job(name="bad", stage="s", func=f"{FAKE}:fail", params={"what": "the test"}),
        Job(name="after", stage="s", func=f"{FAKE}:echo", deps={"x": "bad"}),
    ])
    pool = LocalExecutor(workers=1)
    try:
        result = run_graph(graph, run, pool)
    finally:
        pool.close()
    assert result.status == {"bad": "failed", "after": "skipped"} and not result.ok
    error = result.failures[0]
    assert isinstance(error, JobFailed) and error.name == "bad"
    assert "deliberate failure in the test" in str(error)
    assert "RuntimeError: deliberate failure" in Path(error.log_path).read_text()
    assert not artifact_exists(run, graph.keys["bad"])
    assert not (run / "artifacts").exists() or not any((run / "artifacts").iterdir())


def test_work_directory_is_wiped_unless_the_job_can_resume(tmp_path):
    run = tmp_path / "run"
    for resumable in (False, True):
        graph = JobGraph([Job(name="j", stage="s", func=f"{FAKE}:echo", params={"r": resumable},
                              resumable=resumable)])
        key = graph.keys["j"]
        leftover = run / ".work" / key / "leftover.txt"
        leftover.parent.mkdir(parents=True)
        leftover.write_text("from a killed attempt")
        torn_record = leftover.parent / "._job.json.abc123.tmp"  # killed while writing its record
        torn_record.write_text("{")
        (leftover.parent / "last").mkdir()
        torn_state = leftover.parent / "last" / ".state.pt.x9.tmp"  # a stage's own torn atomic write
        torn_state.write_text("half")
        torn_weights = leftover.parent / ".tmpoANoru"  # safetensors' own temporary, killed mid-save
        torn_weights.write_text("half")
        execute_job(job_spec(graph, "j", run))
        published = artifact_dir(run, key) / "leftover.txt"
        assert published.exists() == resumable
        assert not (artifact_dir(run, key) / torn_record.name).exists()
        assert not (artifact_dir(run, key) / "last" / torn_state.name).exists()
        assert not (artifact_dir(run, key) / torn_weights.name).exists()
    # A second execution of a published job (a duplicate, e.g. a retried Ray task) changes nothing.
    again = execute_job(job_spec(graph, "j", run))
    assert again["duplicate"] is True and again["key"] == key


def test_local_pool_honours_cpu_requests(tmp_path):
    pool = LocalExecutor(workers=2)

    def spans(cpus: float, tag: str) -> list[tuple[float, float]]:
        jobs = [Job(name=f"s{i}", stage="s", func=f"{FAKE}:sleep_job", params={"seconds": 0.5, "i": i, "c": cpus},
                    resources=Resources(cpus=cpus)) for i in range(4)]
        result = run_graph(JobGraph(jobs), tmp_path / tag, pool)
        return sorted((r["summary"]["started"], r["summary"]["finished"]) for r in result.records.values())

    def max_overlap(intervals) -> int:
        return max(sum(1 for s, f in intervals if s <= t < f) for t, _ in intervals)

    try:
        spans(1.0, "warm-up")  # both worker processes exist before anything is measured
        assert max_overlap(spans(2.0, "two")) == 1  # a 2-CPU job fills the 2-slot pool
        assert max_overlap(spans(1.0, "one")) == 2
    finally:
        pool.close()


def test_gpu_request_is_clamped_on_a_machine_without_one(tmp_path):
    graph = JobGraph([Job(name="p", stage="s", func=f"{FAKE}:resources_probe", resources=Resources(2, 1))])
    pool = LocalExecutor(workers=2, gpus=0)
    try:
        with pytest.warns(RuntimeWarning, match="asks for 1 GPU"):
            result = run_graph(graph, tmp_path / "run", pool)
    finally:
        pool.close()
    summary = result.records["p"]["summary"]
    assert (summary["cpus"], summary["gpus"], summary["omp"]) == (2.0, 0.0, "2")


def test_stale_views_are_pruned_and_run_dir_is_exclusive(tmp_path):
    run = tmp_path / "run"
    (run / "closed_loop").mkdir(parents=True)
    os.symlink("nowhere", run / "closed_loop" / "seedwise.parquet")
    os.symlink("nowhere", run / "data")
    graph = JobGraph([Job(name="c", stage="s", func=f"{FAKE}:echo", views={"data": "."})])
    removed = prune_stale_views(run, graph)
    assert removed == [run / "closed_loop" / "seedwise.parquet"]
    assert (run / "data").is_symlink()
    with run_dir_lock(run), pytest.raises(RunDirBusy, match="in use"), run_dir_lock(run):
        pass


def test_a_view_path_taken_by_a_real_directory_is_kept_aside(tmp_path):
    run = tmp_path / "run"
    (run / "report").mkdir(parents=True)
    (run / "report" / "index.html").write_text("made by hand")
    graph = JobGraph([Job(name="r", stage="s", func=f"{FAKE}:echo", views={"report": "."})])
    pool = LocalExecutor(workers=1)
    try:
        with pytest.warns(RuntimeWarning, match="not made by the pipeline"):
            assert run_graph(graph, run, pool).ok
    finally:
        pool.close()
    assert (run / "report").is_symlink() and (run / "report" / "value.json").is_file()
    kept = list(run.glob("report.replaced-*"))
    assert len(kept) == 1 and (kept[0] / "index.html").read_text() == "made by hand"


def test_code_changes_change_keys(tmp_path):
    from aquajepa.pipeline.graph import source_fingerprint

    package = tmp_path / "pkg"
    package.mkdir()
    (package / "a.py").write_text("x = 1\n")
    before = source_fingerprint([package])
    (package / "__pycache__").mkdir()
    (package / "__pycache__" / "a.cpython-311.pyc").write_bytes(b"cache")
    (package / ".DS_Store").write_bytes(b"editor or OS state")
    assert source_fingerprint([package]) == before  # caches and hidden files are not sources
    (package / "a.py").write_text("x = 2\n")
    after = source_fingerprint([package])
    assert after != before
    keys = [JobGraph([Job(name="j", stage="s", func=f"{FAKE}:echo", code=code)]).keys["j"] for code in (before, after)]
    assert keys[0] != keys[1]


def test_fingerprint_covers_the_kernel_and_package_data(tmp_path, monkeypatch):
    # A copy of the real package: editing its C++ kernel must change the training stage's
    # fingerprint (and not the collector's), editing the topic YAML the collector's.
    import shutil
    from pathlib import Path

    import aquajepa
    from aquajepa.pipeline import stages

    package = tmp_path / "aquajepa"
    shutil.copytree(Path(aquajepa.__file__).parent, package, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(stages, "__file__", str(package / "pipeline" / "stages.py"))
    before = stages.stage_code_fingerprints()

    kernel = package / "models" / "kernels" / "group_norm_gelu.cpp"
    kernel.write_text(kernel.read_text() + "\n// edited\n")
    after_kernel = stages.stage_code_fingerprints()
    assert after_kernel["train"] != before["train"]
    assert after_kernel["collect"] == before["collect"] and after_kernel["report"] == before["report"]

    topics = next((package / "data" / "topics").glob("*.yaml"))
    topics.write_text(topics.read_text() + "\n# edited\n")
    after_topics = stages.stage_code_fingerprints()
    assert after_topics["collect"] != after_kernel["collect"] and after_topics["train"] != after_kernel["train"]


def test_each_stage_is_fingerprinted_by_the_stages_it_is_built_from(tmp_path, monkeypatch):
    # Editing the report re-makes only the report; the benchmark's code is the closed loop's (and
    # the report's, which draws its scenes); the bottom modules are everyone's.
    import shutil
    from pathlib import Path

    import aquajepa
    from aquajepa.pipeline import stages

    package = tmp_path / "aquajepa"
    shutil.copytree(Path(aquajepa.__file__).parent, package, ignore=shutil.ignore_patterns("__pycache__"))
    monkeypatch.setattr(stages, "__file__", str(package / "pipeline" / "stages.py"))

    def changed_by(relative: str) -> set[str]:
        before = stages.stage_code_fingerprints()
        path = package / relative
        path.write_text(path.read_text() + "\n# edited\n")
        after = stages.stage_code_fingerprints()
        return {stage for stage in before if before[stage] != after[stage]}

    assert changed_by("evaluation/report.py") == {"report"}
    assert changed_by("evaluation/prediction.py") == {"prediction", "report"}
    assert changed_by("benchmark/runner.py") == {"closed_loop", "report"}
    assert changed_by("control/rollout.py") == {"closed_loop"}
    assert changed_by("facts.py") == set(stages.STAGE_CODE)


def test_projected_makespan_follows_dependencies_and_slots():
    from aquajepa.pipeline.executors import project_makespan

    jobs = [Job(name="root", stage="s", func=f"{FAKE}:echo"),
            *[Job(name=f"leaf{i}", stage="s", func=f"{FAKE}:echo", params={"i": i}, deps={"r": "root"})
              for i in range(4)],
            Job(name="big", stage="s", func=f"{FAKE}:echo", params={"big": 1}, resources=Resources(cpus=2))]
    graph = JobGraph(jobs)
    durations = {"root": 10.0, "leaf0": 5.0, "leaf1": 5.0, "leaf2": 5.0, "leaf3": 5.0, "big": 3.0}
    # One slot: everything in sequence (the 2-CPU job is granted the one CPU there is).
    assert project_makespan(graph, durations, cpus=1) == 33.0
    # Two slots: the big job needs both, so it waits for root; then the leaves run two at a time.
    assert project_makespan(graph, durations, cpus=2) == 10.0 + 3.0 + 5.0 + 5.0
    # Unlimited slots: root then all leaves at once.
    assert project_makespan(graph, durations, cpus=100) == 15.0
    with pytest.raises(ValueError, match="no duration"):
        project_makespan(graph, {"root": 1.0}, cpus=2)
