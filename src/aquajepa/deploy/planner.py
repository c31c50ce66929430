"""The exported planner on onnxruntime and numpy: the robot-side twin of ``PlannerController``.

The graphs (``control.export``) hold everything that is math: the sensor conversion, each
member's encoder, the candidate library, every member's transition and heads, and the cost. This
module keeps what the torch planner keeps between replans (``control.planner.PlannerState``) and
does its bookkeeping, step for step as ``RecedingHorizonPlanner.plan``:

1. residual: ``r <- clip((1 - alpha) r + alpha (v_dvl - v_predicted), -clip, clip)`` where the DVL
   is valid now and the previous prediction started from a valid reading (else frozen);
2. base velocity: the DVL where valid, else the planner's own estimate (the DVL-loss handling);
3. encoders, then the scorer: costs (B, C) of the library;
4. argmin (first minimum, as ``torch.argmin``), the chosen sequence (or its first command held
   for ``execution="first"``), and the new state (previous command = the sequence's last
   command, velocity estimate = base + members' mean dv of the choice + residual).

Two calls: :meth:`OnnxPlanner.plan` (B vehicles, one replan, the (B, K, 8) commands of the next
0.5 s) and :meth:`OnnxPlanner.act` (one vehicle at 10 Hz: replans every ``replan_every`` calls
and returns the (8,) command of this step). Imports numpy, onnxruntime and the manifest only.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from aquajepa.deploy.manifest import (
    ENCODER_INPUTS,
    ENCODER_OUTPUTS,
    SCORER_FILE,
    SCORER_OUTPUTS,
    DeployError,
    encoder_file,
    read_manifest,
)
from aquajepa.facts import ACTION_DIM, DVL_VELOCITY, MASK_FIELDS, PROPRIO_DIM

OPTIMIZATION_LEVELS = ("disable", "basic", "extended", "all")


@dataclass
class PlannerState:
    """Per-vehicle memory between replans (leading axis B), as ``control.planner.PlannerState``."""

    previous_command: np.ndarray  # (B, 8)
    residual: np.ndarray  # (B, 3) m/s
    velocity_estimate: np.ndarray  # (B, 3) m/s: the body velocity expected at the next replan
    pending_model_velocity: np.ndarray  # (B, 3) m/s: the same without the residual
    pending_from_valid: np.ndarray  # (B,) bool

    @classmethod
    def initial(cls, batch: int) -> PlannerState:
        zeros3 = np.zeros((batch, 3), np.float32)
        return cls(np.zeros((batch, ACTION_DIM), np.float32), zeros3.copy(), zeros3.copy(), zeros3.copy(),
                   np.zeros(batch, dtype=bool))


@dataclass
class Plan:
    """One replan: commands (B, K, 8) for steps 0 .. K-1 after it, best_index (B,), costs (B, C),
    base_velocity (B, 3) m/s and the residual used (B, 3) m/s."""

    commands: np.ndarray
    best_index: np.ndarray
    costs: np.ndarray
    base_velocity: np.ndarray
    residual: np.ndarray


def _session(path: Path, threads: int, optimization: str) -> Any:
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = int(threads)
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = {
        "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL, "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
        "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
        "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL}[optimization]
    try:
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as error:  # noqa: BLE001  (onnxruntime raises its own error types)
        detail = " ".join(str(error).split())
        raise DeployError(f"{path}: onnxruntime cannot load it ({type(error).__name__}: {detail[:300]})") from None


class OnnxPlanner:
    """Load an export folder and plan with it.

    Args:
        directory: ``aquajepa export --out`` folder (checked by ``read_manifest``).
        threads: onnxruntime intra-op threads per graph (1 = one core).
        optimization: onnxruntime graph optimization level (``disable``, ``basic``, ``extended``, ``all``).

    ``camera_size`` (H, W) and ``sonar_size`` (beams, bins) are the sensor sizes the graphs take;
    ``horizon`` K, ``replan_every`` and ``num_candidates`` C come from the manifest;
    ``quantization`` is ``"none"`` (float32 graphs) or ``"int8"`` (``aquajepa export --quantize int8``).
    """

    def __init__(self, directory: str | Path, threads: int = 1, optimization: str = "all") -> None:
        if optimization not in OPTIMIZATION_LEVELS:
            raise DeployError(f"optimization must be one of {OPTIMIZATION_LEVELS}, got {optimization!r}")
        if int(threads) < 1:
            raise DeployError(f"threads must be >= 1, got {threads}")
        self.directory = Path(directory)
        self.manifest = read_manifest(self.directory)
        manifest = self.manifest
        self.method: str = manifest["method"]
        self.seeds: list[int] = [int(s) for s in manifest["seeds"]]
        self.camera_size: tuple[int, int] = manifest["camera_size"]
        self.sonar_size: tuple[int, int] = manifest["sonar_size"]
        self.image_size: tuple[int, int] = manifest["image_size"]
        self.horizon = int(manifest["horizon"])
        self.replan_every = int(manifest["replan_every"])
        self.num_candidates = int(manifest["num_candidates"])
        self.execution: str = manifest["execution"]
        residual = manifest["residual"]
        self.use_residual = bool(residual["enabled"])
        self.alpha = np.float32(residual["alpha"])
        self.residual_clip = np.float32(residual["clip"])
        self.needs_images = bool(manifest["needs_images"])
        if self.horizon != self.replan_every:
            raise DeployError(f"{self.directory / 'manifest.json'}: horizon {self.horizon} differs from "
                              f"replan_every {self.replan_every} (a sequence must span one replan interval)")
        if self.execution not in ("sequence", "first"):
            raise DeployError(f"{self.directory / 'manifest.json'}: unknown execution {self.execution!r}")
        quantization = manifest.get("quantization") or {"mode": "none"}
        self.quantization: str = str(quantization.get("mode", "none"))  # "none" (float32) or "int8"
        fused = manifest.get("fused_encoders")
        if fused is not None and [int(s) for s in fused.get("seeds", ())] != self.seeds:
            raise DeployError(f"{self.directory / 'manifest.json'}: fused_encoders seeds {fused.get('seeds')} "
                              f"are not the members' {self.seeds}")
        # The fused graph (every member in one run call, ~10-15 % faster on one core) where the export
        # wrote one, else one session per member; either gives latents (M, B, 64) in the seeds' order.
        self.fused_encoders = (_session(self.directory / str(fused["file"]), threads, optimization)
                               if fused is not None else None)
        self._fused_output = str(fused["output"]) if fused is not None else ""
        self.encoders = ([] if fused is not None else
                         [_session(self.directory / encoder_file(s), threads, optimization) for s in self.seeds])
        self.scorer = _session(self.directory / SCORER_FILE, threads, optimization)
        self._encoder_inputs = [{i.name for i in e.get_inputs()} for e in self.encoders]
        self._fused_inputs = ([n for n in ENCODER_INPUTS if n in {i.name for i in self.fused_encoders.get_inputs()}]
                              if self.fused_encoders is not None else [])
        self.state: PlannerState | None = None
        self._pending: np.ndarray | None = None  # act(): the commands still to run, (K, 8)
        self._step = 0
        self.replanned = False  # whether the last act() call replanned

    # ---------------------------------------------------------------------------------- state
    def reset(self, batch: int = 1) -> None:
        """Forget everything: ``batch`` vehicles at rest (``act`` starts with a replan)."""
        self.state = PlannerState.initial(int(batch))
        self._pending, self._step = None, 0

    # --------------------------------------------------------------------------------- inputs
    def _check(self, name: str, value: Any, shape: tuple[int, ...], dtype: Any, batched: bool) -> np.ndarray:
        array = np.asarray(value)
        if dtype is np.uint8 and array.dtype != np.uint8:
            raise DeployError(f"{name}: must be uint8, got {array.dtype}")
        if tuple(array.shape[1 if batched else 0:]) != shape or (batched and array.ndim != len(shape) + 1):
            lead = "(B, " if batched else "("
            expected = lead + ", ".join(map(str, shape)) + ")"
            raise DeployError(f"{name}: expected shape {expected}, got {tuple(array.shape)}"
                              + (" (the export's camera_size/sonar_size; export again for other sensor sizes)"
                                 if name in ("camera", "sonar") else ""))
        array = array.astype(dtype, copy=False)
        if dtype is not np.uint8 and dtype is not bool and not np.all(np.isfinite(array)):
            raise DeployError(f"{name}: contains non-finite values")
        return array

    def _inputs(self, camera: Any, sonar: Any, proprio: Any, goal_body: Any, dvl_valid: Any, mask: Any,
                batched: bool) -> dict[str, np.ndarray]:
        proprio = self._check("proprio", proprio, (PROPRIO_DIM,), np.float32, batched)
        n = proprio.shape[0] if batched else 1
        if mask is None:
            mask = np.ones((n, len(MASK_FIELDS)) if batched else len(MASK_FIELDS), np.float32)
        if camera is None or sonar is None:
            if self.needs_images:
                raise DeployError(f"camera/sonar: required ({self.method} reads them)")
            camera = np.zeros((n, *self.camera_size, 3) if batched else (*self.camera_size, 3), np.uint8)
            sonar = np.zeros((n, *self.sonar_size) if batched else self.sonar_size, np.float32)
        feeds = {"camera": self._check("camera", camera, (*self.camera_size, 3), np.uint8, batched),
                 "sonar": self._check("sonar", sonar, tuple(self.sonar_size), np.float32, batched),
                 "proprio": proprio, "mask": self._check("mask", mask, (len(MASK_FIELDS),), np.float32, batched),
                 "goal_body": self._check("goal_body", goal_body, (3,), np.float32, batched),
                 "dvl_valid": self._check("dvl_valid", dvl_valid, (), bool, batched)}
        if not batched:
            feeds = {k: v[None] for k, v in feeds.items()}
        sizes = {k: v.shape[0] for k, v in feeds.items()}
        if len(set(sizes.values())) != 1:
            raise DeployError(f"inputs disagree on the batch size: {sizes}")
        return feeds

    # ---------------------------------------------------------------------------------- plan
    def encode(self, feeds: Mapping[str, np.ndarray]) -> np.ndarray:
        """Every member's latent (M, B, 64) of checked, batched encoder inputs (``ENCODER_INPUTS``)."""
        if self.fused_encoders is not None:
            latents: np.ndarray = self.fused_encoders.run([self._fused_output],
                                                          {k: feeds[k] for k in self._fused_inputs})[0]
            return latents
        return np.stack([encoder.run(list(ENCODER_OUTPUTS), {k: feeds[k] for k in wanted})[0]
                         for encoder, wanted in zip(self.encoders, self._encoder_inputs, strict=True)])

    def plan(self, camera: Any, sonar: Any, proprio: Any, goal_body: Any, dvl_valid: Any,
             mask: Any = None) -> Plan:
        """One replan for B vehicles.

        Args:
            camera: uint8 (B, H, W, 3) RGB at ``camera_size`` (None for a model without images).
            sonar: float (B, beams, bins) in [0, 1] at ``sonar_size`` (None likewise).
            proprio: (B, 15) in physical units (``facts.PROPRIO_FIELDS``); DVL entries are zeroed
                inside where ``dvl_valid`` is False, as the closed loop does.
            goal_body: (B, 3) goal displacement in the body frame (m, FLU).
            dvl_valid: (B,) bool DVL lock.
            mask: (B, 3) validity of camera, sonar, proprio (default all 1).

        Returns:
            the :class:`Plan`; ``plan.commands[:, k]`` runs at step k after the replan.
        """
        feeds = self._inputs(camera, sonar, proprio, goal_body, dvl_valid, mask, batched=True)
        return self._plan(feeds)

    def _plan(self, feeds: Mapping[str, np.ndarray]) -> Plan:
        batch = feeds["proprio"].shape[0]
        state = self.state
        if state is None:
            state = PlannerState.initial(batch)
        elif state.residual.shape[0] != batch:
            raise DeployError(f"inputs hold {batch} vehicle(s) but the planner's state {state.residual.shape[0]}; "
                              "call reset(batch) first")
        valid = feeds["dvl_valid"].astype(bool)
        dvl_velocity = feeds["proprio"][:, DVL_VELOCITY]  # read only where valid
        residual = state.residual
        if self.use_residual:  # control.residual.update_residual
            blended = (np.float32(1.0) - self.alpha) * residual + self.alpha * (
                dvl_velocity - state.pending_model_velocity)
            blended = np.clip(blended, -self.residual_clip, self.residual_clip)
            residual = np.where((valid & state.pending_from_valid)[:, None], blended, residual)
        base = np.where(valid[:, None], dvl_velocity, state.velocity_estimate).astype(np.float32)
        latents = self.encode(feeds)
        candidates, dv, _, costs = self.scorer.run(list(SCORER_OUTPUTS), {
            "latents": latents, "goal_body": feeds["goal_body"], "previous_command": state.previous_command,
            "base_velocity": base, "residual": residual.astype(np.float32)})
        best = np.argmin(costs, axis=1)
        rows = np.arange(batch)
        commands = candidates[rows, best]
        if self.execution == "first":
            commands = np.repeat(commands[:, :1], commands.shape[1], axis=1)
        chosen_dv = dv[:, rows, best, :].mean(axis=0)
        self.state = PlannerState(previous_command=commands[:, -1].copy(), residual=residual,
                                  velocity_estimate=base + chosen_dv + residual,
                                  pending_model_velocity=base + chosen_dv, pending_from_valid=valid)
        return Plan(commands, best, costs, base, residual)

    # ----------------------------------------------------------------------------------- act
    def act(self, camera: Any, sonar: Any, proprio: Any, goal_body: Any, dvl_valid: Any,
            mask: Any = None) -> np.ndarray:
        """One vehicle, called every control step (10 Hz): the (8,) thruster command to send now.

        Replans on the first call after :meth:`reset` and then every ``replan_every`` calls, on
        that call's sensors; in between it returns the next command of the chosen sequence (the
        closed loop's ``execution``) and reads nothing but checks every input. camera uint8
        (H, W, 3), sonar (beams, bins), proprio (15,), goal_body (3,) m, dvl_valid bool, mask (3,).
        """
        feeds = self._inputs(camera, sonar, proprio, goal_body, dvl_valid, mask, batched=False)
        if self.state is None or self.state.residual.shape[0] != 1:
            self.reset(1)
        pending = self._pending
        self.replanned = self._step % self.replan_every == 0 or pending is None
        if self.replanned or pending is None:
            pending = self._pending = self._plan(feeds).commands[0]
        command = pending[self._step % self.replan_every]
        self._step += 1
        return np.asarray(command, dtype=np.float64)
