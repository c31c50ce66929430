"""The onnxruntime planner: no torch, act() at 10 Hz, DVL-loss bookkeeping, refused inputs and folders."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from deploy_fixtures import IMAGE, SEEDS, SONAR

from aquajepa.deploy import DeployError, OnnxPlanner
from aquajepa.facts import REPLAN_EVERY

REPO = Path(__file__).resolve().parents[2]


def sensors(batch: int | None, seed: int = 0, dvl_valid: bool = True) -> dict:
    """Random sensors at the export's sizes; batch None = one vehicle without a leading axis."""
    rng = np.random.default_rng(seed)
    lead = () if batch is None else (batch,)
    proprio = rng.normal(size=(*lead, 15)).astype(np.float32)
    proprio[..., 9:13] = [1.0, 0.0, 0.0, 0.0]
    return {"camera": rng.integers(0, 256, (*lead, *IMAGE, 3), dtype=np.uint8),
            "sonar": rng.uniform(0, 1, (*lead, *SONAR)).astype(np.float32), "proprio": proprio,
            "goal_body": np.broadcast_to(np.array([3.0, 1.0, -0.5], np.float32), (*lead, 3)).copy(),
            "dvl_valid": np.full(lead, dvl_valid)}


def test_running_the_planner_imports_no_torch(exported):
    script = (
        "import sys, numpy as np\n"
        "import aquajepa.deploy, aquajepa.deploy.bag_loop\n"
        "from aquajepa.deploy import OnnxPlanner\n"
        f"p = OnnxPlanner({str(exported)!r})\n"
        f"u = p.act(np.zeros(({IMAGE[0]}, {IMAGE[1]}, 3), np.uint8), np.zeros({SONAR}, np.float32),\n"
        "          np.r_[np.zeros(9), 1, 0, 0, 0, 0, 1].astype(np.float32), np.array([2.0, 0, 0]), True)\n"
        "heavy = sorted(m for m in ('torch', 'mujoco', 'safetensors') if m in sys.modules)\n"
        "print(u.shape, heavy)\n")
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=REPO, check=False)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "(8,) []"


def test_act_replans_every_k_steps_and_runs_the_chosen_sequence(exported):
    planner, reference = OnnxPlanner(exported), OnnxPlanner(exported)
    planner.reset()
    reference.reset(1)
    commands, replans = [], []
    for step in range(2 * REPLAN_EVERY + 1):
        s = sensors(None, seed=step)
        commands.append(planner.act(s["camera"], s["sonar"], s["proprio"], s["goal_body"], s["dvl_valid"]))
        replans.append(planner.replanned)
        if step % REPLAN_EVERY == 0:  # the reference replans on the same sensors, batched
            b = sensors(1, seed=step)
            plan = reference.plan(b["camera"], b["sonar"], b["proprio"], b["goal_body"], b["dvl_valid"])
            np.testing.assert_array_equal(np.stack(commands[step:]), plan.commands[0, :1])
            sequence = plan.commands[0]
        else:
            np.testing.assert_array_equal(commands[-1], sequence[step % REPLAN_EVERY])
    assert replans == [k % REPLAN_EVERY == 0 for k in range(2 * REPLAN_EVERY + 1)]
    assert all(c.shape == (8,) and np.all(np.abs(c) <= 0.45 + 1e-6) for c in commands)


def test_dvl_loss_uses_the_planners_estimate_and_freezes_the_residual(exported):
    planner = OnnxPlanner(exported)
    planner.reset(2)
    first = sensors(2, seed=1)
    planner.plan(**{k: first[k] for k in ("camera", "sonar", "proprio", "goal_body", "dvl_valid")})
    second = sensors(2, seed=2)
    planner.plan(**{k: second[k] for k in ("camera", "sonar", "proprio", "goal_body", "dvl_valid")})
    state = planner.state
    estimate, residual = state.velocity_estimate.copy(), state.residual.copy()
    assert np.any(residual != 0)  # both replans had a valid DVL: the residual adapted
    lost = sensors(2, seed=3)
    lost["dvl_valid"] = np.array([False, True])
    plan = planner.plan(**{k: lost[k] for k in ("camera", "sonar", "proprio", "goal_body", "dvl_valid")})
    np.testing.assert_array_equal(plan.base_velocity[0], estimate[0])  # lost: the planner's own estimate
    np.testing.assert_array_equal(plan.base_velocity[1], lost["proprio"][1, :3])  # valid: the DVL
    np.testing.assert_array_equal(plan.residual[0], residual[0])  # frozen while lost
    assert np.any(plan.residual[1] != residual[1])
    assert not planner.state.pending_from_valid[0]
    with pytest.raises(DeployError, match=r"inputs hold 1 vehicle\(s\) but the planner's state 2; call reset"):
        one = sensors(1)
        planner.plan(**{k: one[k] for k in ("camera", "sonar", "proprio", "goal_body", "dvl_valid")})


@pytest.mark.parametrize(("field", "value", "pattern"), [
    ("camera", np.zeros((IMAGE[0] + 1, IMAGE[1], 3), np.uint8), r"^camera: expected shape \(32, 40, 3\)"),
    ("camera", np.zeros((*IMAGE, 3), np.float32), r"^camera: must be uint8"),
    ("sonar", np.zeros(IMAGE, np.float32), r"^sonar: expected shape \(96, 128\), got \(32, 40\)"),
    ("proprio", np.full(15, np.nan, np.float32), r"^proprio: contains non-finite"),
    ("goal_body", np.zeros(2), r"^goal_body: expected shape \(3\)"),
])
def test_bad_inputs_are_one_line_errors_naming_the_field(exported, field, value, pattern):
    planner = OnnxPlanner(exported)
    s = sensors(None)
    s[field] = value
    with pytest.raises(DeployError, match=pattern) as error:
        planner.act(s["camera"], s["sonar"], s["proprio"], s["goal_body"], s["dvl_valid"])
    assert "\n" not in str(error.value)
    assert planner.state is None  # nothing was planned


def _broken_copy(exported: Path, tmp_path: Path, edit) -> Path:
    copy = tmp_path / "copy"
    shutil.copytree(exported, copy)
    edit(copy)
    return copy


def _set_manifest(folder: Path, **fields) -> None:
    path = folder / "manifest.json"
    path.write_text(json.dumps({**json.loads(path.read_text()), **fields}))


@pytest.mark.parametrize(("edit", "pattern"), [
    (lambda d: _set_manifest(d, format_version=2), r"manifest\.json: format_version 2; this aquajepa reads format_version 1"),
    (lambda d: (d / f"encoder_seed{SEEDS[1]}.onnx").unlink(), rf"encoder_seed{SEEDS[1]}\.onnx: missing \(members\[1\]"),
    (lambda d: shutil.copy(d / f"encoder_seed{SEEDS[0]}.onnx", d / f"encoder_seed{SEEDS[1]}.onnx"),
     rf"encoder_seed{SEEDS[1]}\.onnx: contents differ from the digest"),
    (lambda d: (d / "manifest.json").unlink(), r"manifest\.json: not found"),
    (lambda d: _set_manifest(d, camera_size=[32]), r"manifest\.json: field 'camera_size' must be two positive"),
])
def test_unusable_export_folders_are_refused_naming_the_file(exported, tmp_path, edit, pattern):
    folder = _broken_copy(exported, tmp_path, edit)
    with pytest.raises(DeployError, match=pattern) as error:
        OnnxPlanner(folder)
    assert "\n" not in str(error.value)


def test_the_fused_encoders_graph_gives_the_members_latents_and_plans(exported, tmp_path):
    """Two members: ``encoders.onnx`` runs them in one call; an export without it (one session per
    member, as exports before the fusion) loads too and plans the same."""
    manifest = json.loads((exported / "manifest.json").read_text())
    assert manifest["fused_encoders"]["file"] == "encoders.onnx" and manifest["fused_encoders"]["seeds"] == list(SEEDS)
    assert manifest["quantization"] == {"mode": "none"}
    fused = OnnxPlanner(exported)
    assert fused.fused_encoders is not None and fused.encoders == [] and fused.quantization == "none"
    older = {k: v for k, v in manifest.items() if k != "fused_encoders"}
    per_member = _broken_copy(exported, tmp_path, lambda d: (
        (d / "encoders.onnx").unlink(), (d / "manifest.json").write_text(json.dumps(older))))
    separate = OnnxPlanner(per_member)
    assert separate.fused_encoders is None and len(separate.encoders) == len(SEEDS)
    s = sensors(3, seed=4)
    s["dvl_valid"] = np.array([True, False, True])
    feeds = {**{k: s[k] for k in ("camera", "sonar", "proprio", "dvl_valid")}, "mask": np.ones((3, 3), np.float32)}
    latents = fused.encode(feeds)
    assert latents.shape == (len(SEEDS), 3, 64)
    np.testing.assert_allclose(latents, separate.encode(feeds), atol=1e-6)
    inputs = {k: s[k] for k in ("camera", "sonar", "proprio", "goal_body", "dvl_valid")}
    ours, theirs = fused.plan(**inputs), separate.plan(**inputs)
    np.testing.assert_array_equal(ours.best_index, theirs.best_index)
    np.testing.assert_allclose(ours.costs, theirs.costs, atol=1e-5)


def test_exported_gelus_are_fused_by_onnxruntime(exported, tmp_path):
    """The export writes GELU in the order onnxruntime fuses into one Gelu kernel (no Erf left)."""
    import collections

    import onnx
    import onnxruntime as ort

    for graph in (f"encoder_seed{SEEDS[0]}.onnx", "scorer.onnx"):
        assert "Erf" in {n.op_type for n in onnx.load(str(exported / graph)).graph.node}
        options = ort.SessionOptions()
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED
        options.optimized_model_filepath = str(tmp_path / graph)
        options.intra_op_num_threads = 1
        ort.InferenceSession(str(exported / graph), options, providers=["CPUExecutionProvider"])
        ops = collections.Counter(n.op_type for n in onnx.load(str(tmp_path / graph)).graph.node)
        assert ops["Gelu"] >= 1 and ops["Erf"] == 0, ops
