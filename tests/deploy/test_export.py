"""``aquajepa export``: the folder it writes (checked graphs, manifest, digests), what it refuses."""

from __future__ import annotations

import hashlib
import json
import shutil

import numpy as np
import pytest
import torch
from deploy_fixtures import IMAGE, METHOD, SEEDS
from typer.testing import CliRunner

from aquajepa.cli import app
from aquajepa.control.candidates import NUM_CANDIDATES
from aquajepa.control.planner import CostWeights
from aquajepa.control.rollout import load_checked_model
from aquajepa.data.windows import observation_to_tensors
from aquajepa.deploy import OnnxPlanner
from aquajepa.facts import HORIZON

CAMERA = (48, 64)  # a camera larger than the models' 32 x 40: the encoder graph resizes it


def _one_line_exit_2(result, pattern: str) -> None:
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert pattern in lines[0], lines[0]


@pytest.fixture(scope="module")
def single_member_export(trained_models, tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "planner"
    result = CliRunner().invoke(app, ["export", "--models", str(trained_models / METHOD), "--seeds", str(SEEDS[0]),
                                      "--out", str(out), "--camera-size", "x".join(map(str, CAMERA))])
    assert result.exit_code == 0, result.output
    return out, result.output


def test_export_writes_checked_graphs_and_the_planner_manifest(single_member_export, trained_models):
    import onnx

    out, output = single_member_export
    assert output.strip().endswith(f"encoder_seed{SEEDS[0]}.onnx, scorer.onnx, manifest.json")
    assert sorted(p.name for p in out.iterdir()) == ["encoder_seed11.onnx", "manifest.json", "scorer.onnx"]
    for graph in ("encoder_seed11.onnx", "scorer.onnx"):
        onnx.checker.check_model(str(out / graph), full_check=True)
    manifest = json.loads((out / "manifest.json").read_text())
    assert (manifest["format"], manifest["format_version"]) == ("aquajepa-onnx-planner", 1)
    assert manifest["method"] == METHOD and manifest["seeds"] == [SEEDS[0]]
    assert manifest["image_size"] == list(IMAGE) and manifest["camera_size"] == list(CAMERA)
    assert manifest["sonar_size"] == [96, 128] and manifest["horizon"] == HORIZON
    assert manifest["num_candidates"] == NUM_CANDIDATES == len(manifest["candidate_library"]["names"])
    assert manifest["cost_weights"] == CostWeights().__dict__
    assert manifest["residual"] == {"enabled": True, "alpha": 0.25, "clip": 0.2}
    (member,) = manifest["members"]
    checkpoint = trained_models / METHOD / f"seed{SEEDS[0]}"
    for name in ("model.safetensors", "config.json"):
        assert member["checkpoint_sha256"][name] == "sha256:" + hashlib.sha256((checkpoint / name).read_bytes()).hexdigest()
    model = load_checked_model(checkpoint, METHOD)
    np.testing.assert_allclose(member["proprio_mean"], model.proprio_mean.numpy(), rtol=1e-6)


def test_exported_encoder_matches_the_closed_loops_input_path(single_member_export, trained_models):
    """Camera resize + rounding, sonar resize, DVL zeroing and the encoder, against observation_to_tensors."""
    out, _ = single_member_export
    planner = OnnxPlanner(out)
    model = load_checked_model(trained_models / METHOD / f"seed{SEEDS[0]}", METHOD)
    rng = np.random.default_rng(5)
    obs = {"camera": rng.integers(0, 256, (3, *CAMERA, 3), dtype=np.uint8),
           "sonar": rng.uniform(0, 1, (3, 96, 128)).astype(np.float32),
           "proprio": rng.normal(size=(3, 15)).astype(np.float32), "mask": np.ones((3, 3), np.float32)}
    valid = np.array([True, False, True])
    (latent,) = planner.encoders[0].run(None, {**obs, "dvl_valid": valid})
    zeroed = obs["proprio"].copy()
    zeroed[np.ix_(~valid, [0, 1, 2, 14])] = 0.0  # DVL velocity and altitude of the lost row
    with torch.inference_mode():
        expected = model.encode(observation_to_tensors({**obs, "proprio": zeroed}, IMAGE)).z.numpy()
    np.testing.assert_allclose(latent, expected, atol=1e-4)


def test_export_refuses_bad_input_and_writes_nothing(trained_models, tmp_path):
    runner = CliRunner()
    out = tmp_path / "out"
    models = str(trained_models / METHOD)
    _one_line_exit_2(runner.invoke(app, ["export", "--models", models, "--seeds", "11,33", "--out", str(out)]),
                     f"missing member checkpoint(s) {trained_models / METHOD / 'seed33'}")
    _one_line_exit_2(runner.invoke(app, ["export", "--models", str(tmp_path / "nope"), "--out", str(out)]),
                     "no such directory")
    broken = tmp_path / "models" / METHOD
    shutil.copytree(trained_models / METHOD / "seed11", broken / "seed11")
    (broken / "seed11" / "model.safetensors").unlink()
    _one_line_exit_2(runner.invoke(app, ["export", "--models", str(broken), "--seeds", "11", "--out", str(out)]),
                     "model.safetensors not found")
    _one_line_exit_2(runner.invoke(app, ["export", "--models", models, "--seeds", "11", "--out", str(out),
                                         "--camera-size", "48by64"]), "must look like HxW")
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "notes.txt").write_text("mine")
    _one_line_exit_2(runner.invoke(app, ["export", "--models", models, "--seeds", "11", "--out", str(taken)]),
                     "exists and is not an aquajepa export folder")
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["models", "taken"]  # no half-built folder left
    assert [p.name for p in taken.iterdir()] == ["notes.txt"]


def test_export_refuses_bad_quantization_options_and_writes_nothing(trained_models, calibration_store, tmp_path):
    runner = CliRunner()
    out = tmp_path / "out"
    base = ["export", "--models", str(trained_models / METHOD), "--seeds", "11", "--out", str(out)]
    _one_line_exit_2(runner.invoke(app, [*base, "--quantize", "int4"]), "--quantize 'int4': must be one of none, int8")
    _one_line_exit_2(runner.invoke(app, [*base, "--quantize", "int8"]), "--quantize int8 needs --calibration STORE")
    _one_line_exit_2(runner.invoke(app, [*base, "--calibration", str(calibration_store)]),
                     "--calibration is only read with --quantize int8")
    _one_line_exit_2(runner.invoke(app, [*base, "--quantize", "int8", "--calibration", str(tmp_path)]),
                     f"--calibration: {tmp_path}: not an aquajepa episode store")
    _one_line_exit_2(runner.invoke(app, [*base, "--quantize", "int8", "--calibration", str(calibration_store),
                                         "--camera-size", "48x64"]),
                     f"--calibration {calibration_store}: its camera is 32x40, the export's camera size is 48x64")
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no half-built folder left


def test_export_int8_writes_quantized_encoders_and_records_it(trained_models, calibration_store, tmp_path):
    out = tmp_path / "planner"
    result = CliRunner().invoke(app, ["export", "--models", str(trained_models / METHOD), "--seeds", str(SEEDS[0]),
                                      "--out", str(out), "--quantize", "int8", "--calibration", str(calibration_store)])
    assert result.exit_code == 0, result.output
    assert "int8 encoder convolutions" in result.output
    manifest = json.loads((out / "manifest.json").read_text())
    quantization = manifest["quantization"]
    assert quantization["mode"] == "int8" and quantization["calibration"]["store"] == str(calibration_store)
    assert quantization["calibration"]["samples"] == min(64, 40 * quantization["calibration"]["episodes"])  # 4 s at 10 Hz
    planner = OnnxPlanner(out)
    assert planner.quantization == "int8"
    import onnx

    assert "QuantizeLinear" in {n.op_type for n in onnx.load(str(out / f"encoder_seed{SEEDS[0]}.onnx")).graph.node}
    rng = np.random.default_rng(2)
    plan = planner.plan(rng.integers(0, 256, (2, *IMAGE, 3), dtype=np.uint8),
                        rng.uniform(0, 1, (2, 96, 128)).astype(np.float32), rng.normal(size=(2, 15)).astype(np.float32),
                        np.array([[3.0, 1.0, -0.5]] * 2, np.float32), np.array([True, False]))
    assert plan.commands.shape == (2, HORIZON, 8) and np.all(np.isfinite(plan.costs))
