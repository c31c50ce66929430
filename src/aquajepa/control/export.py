"""Export a trained ensemble and the shared planner to ONNX for :mod:`aquajepa.deploy` (docs/deploy.md).

Nothing of the planner is rewritten for the export: the graphs are traced from the torch code
that the closed loop runs, so a change of the candidate library or the cost reaches the exported
planner at the next export.

* ``encoder_seed<S>.onnx`` (one per member) traces the sensor conversion of
  ``data.windows.observation_to_tensors`` (camera resize and rounding, /255; sonar resize), the
  DVL zeroing of lost lock (``models.world_model.zero_dvl``) and ``WorldModel.encode``: raw
  camera uint8 (B, h, w, 3), sonar (B, beams, bins) in [0, 1], proprio (B, 15), mask (B, 3) and
  dvl_valid (B,) bool -> latent (B, 64).
* ``scorer.onnx`` traces ``RecedingHorizonPlanner.score_library`` with every member's
  ``WorldModel.score_candidates`` as the predictor: latents (M, B, 64), goal_body (B, 3),
  previous_command (B, 8), base_velocity (B, 3), residual (B, 3) -> candidates (B, C, K, 8),
  dv (M, B, C, 3), sonar_profile (M, B, C, 32), costs (B, C).

* ``encoders.onnx`` (two or more members): the members' encoder graphs in one graph -> latents
  (M, B, 64), which the runtime runs in one call (``export_optimize.fuse_member_encoders``).

The batch axis B is dynamic; sensor sizes are fixed at export (``camera_size``, ``sonar_size``).
Graphs are float32 (the closed loop's torch planner encodes under bf16 autocast; docs/deploy.md
states the resulting tolerance), GELUs written in the order onnxruntime fuses (the same numbers);
``quantize="int8"`` makes the encoders' convolutions int8 (approximate, opt-in). Every graph passes ``onnx.checker`` and is compared with torch
(float32) on a probe before the folder is published; the folder is built aside and renamed into
place, so ``out`` is either the old export or the whole new one.
"""

from __future__ import annotations

import contextlib
import logging
import shutil
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from aquajepa import __version__
from aquajepa.atomic import atomic_write_json, make_temporary_dir
from aquajepa.control.candidates import PrimitiveBasis, candidate_names
from aquajepa.control.export_optimize import (
    FUSED_LATENTS,
    INT8_SCHEME,
    calibration_observations,
    fuse_member_encoders,
    quantize_encoder_int8,
    reorder_gelu_for_fusion,
)
from aquajepa.control.planner import EnsemblePredictor, RecedingHorizonPlanner
from aquajepa.control.rollout import load_checked_model
from aquajepa.data.windows import camera_tensor_to_model, sonar_tensor_to_model
from aquajepa.deploy.manifest import (
    ENCODER_INPUTS,
    ENCODER_OUTPUTS,
    FORMAT,
    FORMAT_VERSION,
    FUSED_ENCODERS_FILE,
    MANIFEST_FILE,
    SCORER_FILE,
    SCORER_INPUTS,
    SCORER_OUTPUTS,
    DeployError,
    encoder_file,
    sha256_file,
)
from aquajepa.facts import ACTION_DIM, CONTROL_DT, MASK_FIELDS, PROPRIO_DIM, REPLAN_EVERY
from aquajepa.models import fused
from aquajepa.models.world_model import WorldModel, zero_dvl

OPSET = 18  # ONNX Resize with antialiasing (the camera/sonar shrink) needs opset >= 18
DEFAULT_SONAR_SIZE = (96, 128)  # beams x bins of the simulator's sonar fan (sim.SensorConfig)
CHECKPOINT_FILES = ("model.safetensors", "config.json")
# Largest |ORT - torch| allowed on the export probe (float32 both sides; seen ~1e-6).
PROBE_TOLERANCE = 1e-3
QUANTIZE_MODES = ("none", "int8")  # --quantize: float32 graphs, or int8 encoder convolutions (export_optimize)


class EncoderGraph(nn.Module):
    """One member's sensors -> latent path, as ``PlannerController.act`` feeds ``predict_candidates``."""

    def __init__(self, model: WorldModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, camera: torch.Tensor, sonar: torch.Tensor, proprio: torch.Tensor, mask: torch.Tensor,
                dvl_valid: torch.Tensor) -> torch.Tensor:
        size = self.model.image_size
        # camera_uint8_to_unit: x / 255 in float32 (IEEE division, the same bits as numpy's).
        images = camera_tensor_to_model(camera.permute(0, 3, 1, 2), size).to(torch.float32) / 255.0
        inputs = {"camera": images, "sonar": sonar_tensor_to_model(sonar, size),
                  "proprio": zero_dvl(proprio, dvl_valid), "mask": mask}
        return self.model.encode(inputs).z.float()


class ScorerGraph(nn.Module):
    """The planner's stateless core over every member: ``RecedingHorizonPlanner.score_library``."""

    def __init__(self, planner: RecedingHorizonPlanner, ensemble: EnsemblePredictor) -> None:
        super().__init__()
        self.members = nn.ModuleList(ensemble.models)
        self.planner = planner
        self.ensemble = ensemble

    def forward(self, latents: torch.Tensor, goal_body: torch.Tensor, previous_command: torch.Tensor,
                base_velocity: torch.Tensor, residual: torch.Tensor) -> tuple[torch.Tensor, ...]:
        scores = self.planner.score_library(
            lambda candidates, dt: self.ensemble.score_latents(latents, candidates, dt),
            goal_body, previous_command, base_velocity, residual)
        return scores.candidates, scores.dv, scores.sonar_profile, scores.costs


@contextlib.contextmanager
def _quiet_exporter() -> Iterator[None]:
    """The exporter logs optional-operator notes (torchvision) and progress lines; keep the CLI's output ours."""
    loggers = [logging.getLogger(name) for name in ("torch.onnx", "torch.export", "torch._export", "onnxscript", "onnx_ir")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        with contextlib.redirect_stdout(None), warnings.catch_warnings(), fused.disabled(), torch.no_grad():
            warnings.simplefilter("ignore")
            yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def _export_graph(module: nn.Module, args: tuple[torch.Tensor, ...], names: Sequence[str],
                  outputs: Sequence[str], dynamic: dict[str, Any], path: Path) -> None:
    import onnx

    with _quiet_exporter():
        torch.onnx.export(module.eval(), args, str(path), input_names=list(names), output_names=list(outputs),
                          dynamic_shapes=dynamic, dynamo=True, opset_version=OPSET, verbose=False,
                          external_data=False)
    graph = onnx.load(str(path))
    if reorder_gelu_for_fusion(graph):  # the same numbers, in the order onnxruntime fuses into one Gelu
        onnx.save(graph, str(path))
    onnx.checker.check_model(str(path), full_check=True)


def _probe_inputs(batch: int, camera_size: tuple[int, int], sonar_size: tuple[int, int],
                  generator: torch.Generator) -> dict[str, torch.Tensor]:
    """Random sensors for tracing and the export check (rows with the DVL lost and a camera masked)."""
    mask = torch.ones(batch, len(MASK_FIELDS))
    mask[0, 0] = 0.0
    return {"camera": torch.randint(0, 256, (batch, *camera_size, 3), dtype=torch.uint8, generator=generator),
            "sonar": torch.rand(batch, *sonar_size, generator=generator),
            "proprio": torch.randn(batch, PROPRIO_DIM, generator=generator),
            "mask": mask,
            "dvl_valid": torch.arange(batch) % 2 == 1}


def _run_graph(path: Path, feeds: dict[str, Any], names: Sequence[str]) -> list[np.ndarray]:
    """``names`` of the graph at ``path`` on the inputs it takes from ``feeds`` (tensors or arrays)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1  # a probe: the export need not take every core
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    wanted = {i.name for i in session.get_inputs()}
    return session.run(list(names), {k: np.asarray(v) for k, v in feeds.items() if k in wanted})


def _check_outputs(path: Path, got: Sequence[np.ndarray], expected: Sequence[np.ndarray], names: Sequence[str],
                   against: str) -> None:
    for name, ours, theirs in zip(names, got, expected, strict=True):
        error = float(np.max(np.abs(ours - theirs))) if ours.size else 0.0
        if ours.shape != tuple(theirs.shape) or not error <= PROBE_TOLERANCE:
            raise RuntimeError(f"{path.name}: output {name!r} differs from {against} (shape {ours.shape} vs "
                               f"{tuple(theirs.shape)}, max |diff| {error:.3g})")


def _check_against_torch(path: Path, module: nn.Module, feeds: dict[str, torch.Tensor], names: Sequence[str]) -> None:
    """Run the exported graph in onnxruntime on ``feeds`` and compare every output with torch's."""
    got = _run_graph(path, feeds, names)
    with fused.disabled(), torch.no_grad():
        expected = module(*feeds.values())
    expected = expected if isinstance(expected, tuple) else (expected,)
    _check_outputs(path, got, [e.numpy() for e in expected], names, "torch")


def _publish(built: Path, out: Path) -> None:
    """Put the finished folder ``built`` at ``out``: a previous export there is replaced as a whole."""
    if out.exists():
        old = make_temporary_dir(out.parent, f".{out.name}.old-")
        old.rmdir()
        out.rename(old)
        built.rename(out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        built.rename(out)


DEPLOY_PACKAGES = ("onnx", "onnxruntime", "onnxscript")  # torch.onnx's exporter needs onnxscript


def check_deploy_packages() -> None:
    """DeployError naming the missing packages of the ``[deploy]`` extra, if any."""
    import importlib.util

    missing = [name for name in DEPLOY_PACKAGES if importlib.util.find_spec(name) is None]
    if missing:
        raise DeployError(f"the ONNX export needs {', '.join(missing)}: pip install 'aquajepa[deploy]'")


def check_out_dir(out: Path) -> None:
    """DeployError unless ``out`` is absent, an empty folder or an earlier export (which is replaced)."""
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / MANIFEST_FILE).is_file())):
        raise DeployError(f"--out {out}: exists and is not an aquajepa export folder (give a new or empty folder)")


def export_planner(checkpoints: Sequence[str | Path], out: str | Path, method: str | None = None,
                   camera_size: tuple[int, int] | None = None,
                   sonar_size: tuple[int, int] = DEFAULT_SONAR_SIZE, execution: str = "sequence",
                   quantize: str = "none", calibration: str | Path | None = None) -> dict[str, Any]:
    """Export the ensemble of ``checkpoints`` (one per member, ``<method>/seed<S>`` dirs) to ``out``.

    ``method`` defaults to the first checkpoint's; ``camera_size`` (H, W) of the camera images
    the runtime is given (default the models' image size) and ``sonar_size`` (beams, bins) of its
    sonar are fixed in the graphs. ``quantize="int8"`` quantizes the encoders' convolutions,
    calibrated on observations of the episode store ``calibration`` (``export_optimize``; the
    numbers change, docs/deploy.md). With two or more members the encoders are also written
    fused into one graph (``encoders.onnx``), which the runtime runs. Returns the manifest.
    Raises ValueError (a checkpoint that cannot drive the planner, members that disagree, a bad
    ``out``, ``quantize`` or calibration store) before anything is written.
    """
    from aquajepa.train.checkpoint import read_config

    out = Path(out)
    check_deploy_packages()
    check_out_dir(out)
    if quantize not in QUANTIZE_MODES:
        raise DeployError(f"--quantize {quantize!r}: must be one of {', '.join(QUANTIZE_MODES)}")
    if (quantize == "int8") != (calibration is not None):
        raise DeployError("--quantize int8 needs --calibration STORE (an episode store of the vehicle's sensors)"
                          if calibration is None else "--calibration is only read with --quantize int8")
    paths = [Path(c) for c in checkpoints]
    if not paths:
        raise DeployError("no checkpoints to export")
    for path in paths:
        if not path.is_dir():
            raise DeployError(f"{path}: missing checkpoint directory")
    if method is None:
        method = str(read_config(paths[0])["method"])
    models = [load_checked_model(path, method) for path in paths]
    seeds = [int(m.seed) for m in models]
    if len(set(seeds)) != len(seeds):
        raise DeployError(f"checkpoints {[str(p) for p in paths]} repeat a training seed ({seeds})")
    ensemble = EnsemblePredictor(models)
    planner = RecedingHorizonPlanner(ensemble, PrimitiveBasis.from_allocation(), execution=execution)
    image_size = (int(models[0].image_size[0]), int(models[0].image_size[1]))
    camera = (int(camera_size[0]), int(camera_size[1])) if camera_size else image_size
    sonar = (int(sonar_size[0]), int(sonar_size[1]))
    generator = torch.Generator().manual_seed(0)
    batch = torch.export.Dim("batch", min=1, max=4096)
    quantization: dict[str, Any] = {"mode": quantize}
    if quantize == "int8":
        assert calibration is not None  # refused above without --calibration
        calibration_feeds, quantization["calibration"] = calibration_observations(calibration, camera, sonar)
        quantization["scheme"] = INT8_SCHEME

    out.parent.mkdir(parents=True, exist_ok=True)
    build = make_temporary_dir(out.parent, f".{out.name}.export-")
    try:
        members = []
        probe = _probe_inputs(3, camera, sonar, generator)  # B = 3: not specialized to 1
        latents = []
        for path, model in zip(paths, models, strict=True):
            graph, file = EncoderGraph(model), build / encoder_file(model.seed)
            _export_graph(graph, tuple(probe.values()), ENCODER_INPUTS, ENCODER_OUTPUTS,
                          {name: {0: batch} for name in ENCODER_INPUTS}, file)
            _check_against_torch(file, graph, probe, ENCODER_OUTPUTS)
            if quantize == "int8":
                fp32 = file.with_suffix(".fp32.onnx")
                file.rename(fp32)
                error = quantize_encoder_int8(fp32, file, calibration_feeds)
                fp32.unlink()
                quantization["max_latent_difference"] = max(quantization.get("max_latent_difference", 0.0), error)
            with fused.disabled(), torch.no_grad():
                latents.append(graph(*probe.values()))
            members.append({"seed": model.seed, "file": file.name, "sha256": sha256_file(file),
                            "checkpoint": str(path),
                            "checkpoint_sha256": {n: sha256_file(path / n) for n in CHECKPOINT_FILES},
                            "proprio_mean": model.proprio_mean.tolist(),
                            "proprio_std": (1.0 / model.proprio_inv_std).tolist()})
        state = {"latents": torch.stack(latents), "goal_body": torch.randn(3, 3, generator=generator) * 4,
                 "previous_command": torch.rand(3, ACTION_DIM, generator=generator) * 0.6 - 0.3,
                 "base_velocity": torch.randn(3, 3, generator=generator) * 0.2,
                 "residual": torch.randn(3, 3, generator=generator) * 0.05}
        fused_entry = None
        if len(members) > 1:
            file = build / FUSED_ENCODERS_FILE
            fuse_member_encoders([build / m["file"] for m in members], file)
            separate = np.stack([_run_graph(build / m["file"], probe, ENCODER_OUTPUTS)[0] for m in members])
            _check_outputs(file, _run_graph(file, probe, [FUSED_LATENTS]), [separate], [FUSED_LATENTS],
                           "the members' graphs")
            fused_entry = {"file": file.name, "sha256": sha256_file(file), "seeds": seeds, "output": FUSED_LATENTS}
        scorer, file = ScorerGraph(planner, ensemble), build / SCORER_FILE
        dynamic = {name: {0: batch} for name in SCORER_INPUTS}
        dynamic["latents"] = {1: batch}
        _export_graph(scorer, tuple(state.values()), SCORER_INPUTS, SCORER_OUTPUTS, dynamic, file)
        _check_against_torch(file, scorer, state, SCORER_OUTPUTS)
        with torch.no_grad():
            num_candidates = int(scorer(*state.values())[0].shape[1])
        names = candidate_names(planner.horizon)
        manifest = {
            "format": FORMAT, "format_version": FORMAT_VERSION, "aquajepa_version": __version__,
            "torch_version": torch.__version__, "opset": OPSET,
            "method": method, "seeds": seeds, "image_size": list(image_size), "camera_size": list(camera),
            "sonar_size": list(sonar), "horizon": planner.horizon, "replan_every": REPLAN_EVERY,
            "control_dt": CONTROL_DT, "planning_dt": planner.dt, "num_candidates": num_candidates,
            "needs_images": ensemble.needs_images, "execution": planner.execution,
            "cost_weights": asdict(planner.weights),
            "residual": {"enabled": planner.use_residual, "alpha": planner.alpha, "clip": planner.residual_clip},
            "candidate_library": {
                "names": names if len(names) == num_candidates else None,
                "basis_patterns": planner.basis.patterns.tolist(),
                "description": "control.candidates.build_candidates, traced into scorer.onnx"},
            "inputs": {"encoder": list(ENCODER_INPUTS), "scorer": list(SCORER_INPUTS)},
            "outputs": {"encoder": list(ENCODER_OUTPUTS), "scorer": list(SCORER_OUTPUTS)},
            "members": members,
            "scorer": {"file": SCORER_FILE, "sha256": sha256_file(file)},
            "quantization": quantization,
        }
        if fused_entry is not None:
            manifest["fused_encoders"] = fused_entry
        atomic_write_json(build / MANIFEST_FILE, manifest, indent=1)
        _publish(build, out)
    except BaseException:
        shutil.rmtree(build, ignore_errors=True)
        raise
    return manifest
