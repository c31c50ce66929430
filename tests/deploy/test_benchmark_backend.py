"""``aquajepa benchmark --controller-backend onnx``: the study on the exported planner."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
from deploy_fixtures import METHOD, SEEDS
from typer.testing import CliRunner

from aquajepa.benchmark.runner import run_study
from aquajepa.benchmark.shards import load_trajectory
from aquajepa.cli import app
from aquajepa.sim import factorial_scenarios

pytestmark = pytest.mark.slow  # a recorded closed loop / a study, and exports: tens of seconds


@pytest.fixture(scope="module")
def short_scenarios():
    chosen = [s for s in factorial_scenarios(1) if s.jerlov == 0.10 and s.layout != "north_slalom"][:2]
    return [replace(s, duration=3.0, dvl_loss_windows=((1.0, 2.0),)) for s in chosen]


def test_onnx_backend_runs_the_study_on_the_export_and_matches_torch(trained_models, exported, short_scenarios,
                                                                     tmp_path):
    common = {"scenarios": short_scenarios, "methods": [METHOD], "seeds": SEEDS, "progress": False}
    torch_table = run_study(trained_models, "ensemble", tmp_path / "torch", **common)
    out = tmp_path / "onnx"
    cached = out / "onnx" / METHOD / "seed-1"
    shutil.copytree(exported, cached)  # an export of the same checkpoints and sensors: reused, not redone
    stamp = (cached / "manifest.json").stat().st_mtime_ns
    onnx_table = run_study(trained_models, "ensemble", out, controller_backend="onnx", **common)
    assert (cached / "manifest.json").stat().st_mtime_ns == stamp
    assert json.loads((out / "study.json").read_text())["controller_backend"] == "onnx"
    assert "controller_backend" not in json.loads((tmp_path / "torch" / "study.json").read_text())
    assert list(onnx_table["scenario_id"]) == list(torch_table["scenario_id"])
    for sid in onnx_table["scenario_id"]:
        ours, theirs = (load_trajectory(d, METHOD, -1, sid) for d in (out, tmp_path / "torch"))
        np.testing.assert_array_equal(ours["chosen_candidate"], theirs["chosen_candidate"])
        np.testing.assert_allclose(ours["position"], theirs["position"], atol=1e-9)
    with pytest.raises(ValueError, match="holds a different run"):  # a resume never mixes the backends
        run_study(trained_models, "ensemble", out, **common)


def test_a_changed_checkpoint_is_exported_again(trained_models, exported, short_scenarios, tmp_path):
    cached = tmp_path / "out" / "onnx" / METHOD / "seed-1"
    shutil.copytree(exported, cached)
    manifest = json.loads((cached / "manifest.json").read_text())
    manifest["members"][0]["checkpoint_sha256"]["config.json"] = "sha256:" + "0" * 64  # as if retrained
    (cached / "manifest.json").write_text(json.dumps(manifest))
    run_study(trained_models, "ensemble", tmp_path / "out", scenarios=short_scenarios[:1], methods=[METHOD],
              seeds=SEEDS, progress=False, controller_backend="onnx")
    fresh = json.loads((cached / "manifest.json").read_text())
    assert fresh["members"][0]["checkpoint_sha256"] == json.loads(
        (exported / "manifest.json").read_text())["members"][0]["checkpoint_sha256"]


def test_unknown_backend_is_refused_before_any_work(trained_models, tmp_path):
    result = CliRunner().invoke(app, ["benchmark", "--models", str(trained_models), "--study", "ensemble",
                                      "--out", str(tmp_path / "out"), "--controller-backend", "tensorrt"])
    assert result.exit_code == 2
    assert result.output.strip() == "error: controller backend must be one of torch, onnx, got 'tensorrt'"
    assert not (tmp_path / "out").exists()
