"""Batched, paired, resumable closed-loop benchmark (SPEC section 7).

Every controller of a study drives the same factorial scenarios; all pending scenarios of one
controller run in one lockstep :class:`~aquajepa.sim.BatchedUnderwaterEnv`, so model inference
is batched across episodes. Pairing is structural: a scenario fully defines its world (map,
pose, current, lighting, dynamics, DVL schedule) and every controller gets the same list.

On disk (``out_dir``)::

    study.json                                   what was asked (study, image size, scenario ids)
    shards/<method>/seed<S>/controller.json      fingerprint of the controller's checkpoints
    shards/<method>/seed<S>/<scenario>.parquet   one row per finished episode (the completion mark)
    shards/<method>/seed<S>/<scenario>.npz       its trajectory
    episodes.parquet                             every finished row of the study, rebuilt at the end

Each shard is written to a temporary name and renamed, trajectory first; a rerun skips scenarios
whose row exists, so a killed run restarts where it stopped and duplicates nothing.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from aquajepa.atomic import atomic_write as _atomic_write

STUDIES: dict[str, tuple[str, ...]] = {
    "ensemble": ("reactive", "state_only", "aquajepa_base", "supervised", "recurrent", "aquajepa_robust"),
    "seedwise": ("aquajepa_base", "aquajepa_c", "aquajepa_s", "state_only", "supervised_nodrop",
                 "recurrent_nodrop"),
}
TRAINING_SEEDS = (11, 22, 33)
REACTIVE = "reactive"
ENSEMBLE_SEED = -1
SUCCESS_RADIUS = 1.0  # m, terminal goal error
DEFAULT_IMAGE_SIZE = (96, 128)
RECORD_COLUMNS = ("study", "method", "seed", "scenario_id", "layout", "jerlov", "regime", "replicate", "cell",
                  "success", "final_error", "mean_error", "collision", "min_clearance", "command_tv",
                  "wall_time")
# proprio layout (docs/interfaces.md): DVL velocity 0:3, DVL altitude 14.
DVL_VELOCITY = slice(0, 3)
DVL_ALTITUDE = 14


# ------------------------------------------------------------------------------ pure helpers
def quaternion_to_matrix(quaternion: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) body->world from unit quaternions (..., 4) ordered w, x, y, z."""
    q = np.asarray(quaternion, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def goal_in_body(goal: np.ndarray, position: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
    """Goal displacement in the body frame (N, 3) m from world goal/position (N, 3) and quaternion (N, 4)."""
    rotation = quaternion_to_matrix(quaternion)
    return np.einsum("nji,nj->ni", rotation, np.asarray(goal) - np.asarray(position))


def zero_invalid_dvl(proprio: np.ndarray, dvl_valid: np.ndarray) -> np.ndarray:
    """Copy of proprio (N, 15) with DVL velocity and altitude zeroed where ``dvl_valid`` (N,) is False.

    The simulator already reports zeros during lost lock; the loop enforces it so that no method
    can ever see a velocity the DVL did not deliver.
    """
    out = np.array(proprio, dtype=np.float32, copy=True)
    lost = ~np.asarray(dvl_valid, dtype=bool)
    out[lost, DVL_VELOCITY] = 0.0
    out[lost, DVL_ALTITUDE] = 0.0
    return out


def episode_metrics(distance: np.ndarray, clearance: np.ndarray, collision: np.ndarray,
                    commands: np.ndarray) -> dict[str, Any]:
    """Closed-loop outcomes of one episode.

    Args:
        distance: (T,) goal error (m, 3-D) after each of the T steps.
        clearance: (T + 1,) hull-to-obstacle clearance (m) at reset and after each step.
        collision: (T,) bool contact during each step.
        commands: (T, 8) executed commands.

    Returns:
        success (final error <= 1 m), final_error, mean_error (over the T post-step samples),
        collision (any), min_clearance, command_tv (sum over t >= 1 of |u_t - u_{t-1}|_1).
    """
    distance = np.asarray(distance, dtype=np.float64)
    final = float(distance[-1])
    return {
        "success": bool(final <= SUCCESS_RADIUS),
        "final_error": final,
        "mean_error": float(distance.mean()),
        "collision": bool(np.any(collision)),
        "min_clearance": float(np.min(clearance)),
        "command_tv": float(np.abs(np.diff(np.asarray(commands, dtype=np.float64), axis=0)).sum()),
    }


def observation_digest(obs: dict[str, np.ndarray], index: int) -> str:
    """SHA-256 of one environment's observation (every array, in key order): the pairing witness."""
    digest = hashlib.sha256()
    for key in sorted(obs):
        digest.update(key.encode())
        digest.update(np.ascontiguousarray(obs[key][index]).tobytes())
    return digest.hexdigest()


def scenario_factors(scenario) -> dict[str, Any]:
    """layout, jerlov, regime, replicate and cell of a factorial scenario (id ``layout/jX/regime/rK``)."""
    parts = scenario.scenario_id.split("/")
    if len(parts) != 4 or not parts[3].startswith("r") or parts[2] not in ("nominal", "shifted"):
        raise ValueError(f"scenario_id {scenario.scenario_id!r} is not a factorial id 'layout/jX.XX/regime/rK'")
    return {"layout": scenario.layout, "jerlov": float(scenario.jerlov), "regime": parts[2],
            "replicate": int(parts[3][1:]), "cell": "/".join(parts[:3])}


def shard_name(scenario_id: str) -> str:
    """File-name stem of a scenario's shard (``/`` -> ``__``)."""
    return scenario_id.replace("/", "__")


# ------------------------------------------------------------------------------ controllers
@dataclass(frozen=True)
class ControllerSpec:
    """One closed-loop controller of a study: a method with its checkpoints (none for reactive)."""

    method: str
    seed: int
    checkpoints: tuple[Path, ...] = ()

    @property
    def label(self) -> str:
        return self.method if self.seed == ENSEMBLE_SEED else f"{self.method}/seed{self.seed}"


def controller_keys(study: str, seeds: Sequence[int] = TRAINING_SEEDS,
                    methods: Sequence[str] | None = None) -> list[tuple[str, int]]:
    """(method, seed) of every controller of ``study`` (seed -1 for ensembles and reactive).

    Raises ValueError for an unknown study or a method that is not part of it.
    """
    if study not in STUDIES:
        raise ValueError(f"unknown study {study!r}; choose one of {', '.join(STUDIES)}")
    if methods is not None:
        unknown = sorted(set(methods) - set(STUDIES[study]))
        if unknown:
            raise ValueError(f"method(s) {unknown} are not in the {study!r} study ({', '.join(STUDIES[study])})")
    keys = []
    for method in STUDIES[study]:
        if methods is not None and method not in methods:
            continue
        if method == REACTIVE or study == "ensemble":
            keys.append((method, ENSEMBLE_SEED))
        else:
            keys += [(method, int(s)) for s in seeds]
    return keys


def study_controllers(models_dir: str | Path | None, study: str, seeds: Sequence[int] = TRAINING_SEEDS,
                      methods: Sequence[str] | None = None) -> list[ControllerSpec]:
    """The controllers of ``study`` (or its ``methods``) with checkpoint dirs ``models_dir/<method>/seed<S>``.

    Raises ValueError for an unknown study or method, a missing models directory or checkpoint dir.
    """
    keys = controller_keys(study, seeds, methods)
    if any(method != REACTIVE for method, _ in keys) and (models_dir is None or not Path(models_dir).is_dir()):
        raise ValueError(f"models directory {models_dir} does not exist")
    specs = []
    for method, seed in keys:
        if method == REACTIVE:
            specs.append(ControllerSpec(REACTIVE, ENSEMBLE_SEED))
            continue
        members = seeds if seed == ENSEMBLE_SEED else (seed,)
        specs.append(ControllerSpec(method, seed, tuple(Path(models_dir) / method / f"seed{s}" for s in members)))
    missing = [str(c) for spec in specs for c in spec.checkpoints if not c.is_dir()]
    if missing:
        raise ValueError(f"missing checkpoint directories: {', '.join(missing)}")
    return specs


def load_checked_model(checkpoint: Path, method: str):
    """Load a world model and check it is ``method``, was trained with the candidate library's
    horizon K and predicts ``dv`` (3) and ``sonar_profile`` (32).

    Raises ValueError naming the checkpoint otherwise.
    """
    import torch

    from aquajepa.control.candidates import HORIZON
    from aquajepa.train.checkpoint import load_world_model

    try:
        model = load_world_model(checkpoint)
    except (ValueError, OSError) as error:
        raise ValueError(f"checkpoint {checkpoint} cannot drive the planner: {error}") from None
    if getattr(model, "method", method) != method:
        raise ValueError(f"checkpoint {checkpoint} holds method {model.method!r}, expected {method!r}")
    if not callable(getattr(model, "predict_candidates", None)):
        raise ValueError(f"checkpoint {checkpoint}: model has no predict_candidates")
    if model.horizon != HORIZON:
        raise ValueError(f"checkpoint {checkpoint} was trained with horizon {model.horizon}, but the planner's "
                         f"candidate library has horizon {HORIZON}")
    h, w = model.image_size
    probe = {"camera": torch.zeros(1, 3, h, w), "sonar": torch.zeros(1, 1, h, w),
             "proprio": torch.zeros(1, 15), "mask": torch.ones(1, 3)}
    out = model.predict_candidates(probe, torch.zeros(1, 2, HORIZON, 8), torch.full((1, 1), 0.5))
    expected = {"dv": (1, 2, 3), "sonar_profile": (1, 2, 32)}
    for key, shape in expected.items():
        if key not in out or tuple(out[key].shape) != shape:
            got = tuple(out[key].shape) if key in out else "missing"
            raise ValueError(f"checkpoint {checkpoint} ({method}) lacks the planner head {key!r} "
                             f"with shape {shape} (got {got})")
    return model


class PlannerController:
    """The shared planner driven by a predictor (one model, an ensemble or an oracle)."""

    def __init__(self, predictor, basis, use_residual: bool = True) -> None:
        from aquajepa.control.planner import RecedingHorizonPlanner

        self.predictor = predictor
        self.planner = RecedingHorizonPlanner(predictor, basis, use_residual=use_residual)

    @property
    def needs_images(self) -> bool:
        """Whether any member reads camera or sonar; if not, the loop need not render them."""
        models = getattr(self.predictor, "models", None)
        if models is None:
            return self.predictor.image_size is not None
        return any(getattr(m.config, "use_camera", True) or getattr(m.config, "use_sonar", True) for m in models)

    def reset(self, batch: int) -> None:
        self.planner.reset(batch)

    def act(self, obs: dict[str, np.ndarray], goal_body: np.ndarray, dvl_valid: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
        """(N, 8) commands and (N,) chosen candidate index from the observations at a replan.

        ``obs`` may lack camera and sonar only when no member reads them (``needs_images``
        False); blank images of the model size are passed instead.
        """
        import torch

        proprio = zero_invalid_dvl(obs["proprio"], dvl_valid)
        inputs = {"proprio": torch.from_numpy(proprio), "mask": torch.from_numpy(np.asarray(obs["mask"], np.float32))}
        if self.predictor.image_size is not None:
            from aquajepa.data.windows import observation_to_tensors

            h, w = self.predictor.image_size
            if "camera" in obs and "sonar" in obs:
                inputs = observation_to_tensors({**obs, "proprio": proprio}, (h, w))
            elif self.needs_images:
                raise ValueError("the planner's models read camera/sonar but the observation has none")
            else:
                n = proprio.shape[0]
                inputs.update(camera=torch.zeros(n, 3, h, w), sonar=torch.zeros(n, 1, h, w))
        inputs["dvl_valid"] = torch.from_numpy(np.asarray(dvl_valid, dtype=np.float32))
        result = self.planner.plan(inputs, torch.from_numpy(proprio[:, DVL_VELOCITY]),
                                   torch.from_numpy(np.asarray(dvl_valid, dtype=bool)),
                                   torch.from_numpy(goal_body.astype(np.float32)))
        return result.commands.numpy().astype(np.float64), result.best_index.numpy()


class ReactiveController:
    """The model-free goal-seeking law of :mod:`aquajepa.control.reactive` (reads the raw sonar)."""

    needs_images = True  # it reads the raw sonar (the simulator renders camera and sonar together)

    def __init__(self, basis) -> None:
        self.basis = basis

    def reset(self, batch: int) -> None:
        del batch

    def act(self, obs: dict[str, np.ndarray], goal_body: np.ndarray, dvl_valid: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
        import torch

        from aquajepa.control.reactive import reactive_command

        proprio = zero_invalid_dvl(obs["proprio"], dvl_valid)
        command = reactive_command(self.basis, torch.from_numpy(goal_body.astype(np.float32)),
                                   torch.from_numpy(proprio[:, DVL_VELOCITY]),
                                   torch.from_numpy(np.asarray(dvl_valid, dtype=bool)), obs["sonar"])
        return command.numpy().astype(np.float64), np.full(len(goal_body), -1)


def build_controller(spec: ControllerSpec, models: dict[Path, Any], basis):
    """The runnable controller of ``spec`` from already loaded (checked) models."""
    if spec.method == REACTIVE:
        return ReactiveController(basis)
    from aquajepa.control.planner import EnsemblePredictor

    return PlannerController(EnsemblePredictor([models[c] for c in spec.checkpoints]), basis)


# ------------------------------------------------------------------------------ the lockstep loop
@dataclass
class EpisodeResult:
    """Metrics and trajectory of one finished episode."""

    scenario: Any
    metrics: dict[str, Any]
    trajectory: dict[str, np.ndarray] = field(repr=False)


def run_episodes(controller, scenarios: Sequence, sensors, on_step: Callable[[], None] | None = None,
                 env_factory: Callable[[list, Any], Any] | None = None,
                 skip_unused_images: bool = False) -> list[EpisodeResult]:
    """Drive ``controller`` through ``scenarios`` (equal durations) in one lockstep batch.

    Replans every 5 steps (2 Hz) on full observations and holds the command in between, where
    camera and sonar are not rendered. With ``skip_unused_images`` (the study runner), a
    controller whose ``needs_images`` is False (the state-only ensemble) never has them rendered
    after the reset (whose observation is the pairing witness); its episodes are unchanged, since
    no member reads them. ``wall_time`` is the batch's wall time divided by N.
    ``env_factory(scenarios, sensors)`` replaces ``BatchedUnderwaterEnv`` (oracles, instrumentation).
    """
    from aquajepa.control.planner import REPLAN_EVERY
    from aquajepa.sim import CONTROL_DT, BatchedUnderwaterEnv

    durations = {float(s.duration) for s in scenarios}
    if len(durations) != 1:
        raise ValueError(f"scenarios of one batch must share a duration, got {sorted(durations)}")
    steps = int(round(durations.pop() / CONTROL_DT))
    n = len(scenarios)
    render_images = not skip_unused_images or bool(getattr(controller, "needs_images", True))
    start = time.perf_counter()
    env = (env_factory or BatchedUnderwaterEnv)(list(scenarios), sensors)
    try:
        obs, info = env.reset()
        digests = [observation_digest(obs, i) for i in range(n)]
        controller.reset(n)
        position = [np.asarray(info["position"], np.float64)]
        quaternion = [np.asarray(info["quaternion"], np.float64)]
        clearance = [np.asarray(info["min_clearance"], np.float64)]
        dvl_valid = [np.asarray(info["dvl_valid"], bool)]
        times = [np.asarray(info["time"], np.float64)]
        distance, collision, commands_log, replans, chosen = [], [], [], [], []
        done = np.zeros(n, dtype=bool)
        commands = np.zeros((n, 8))
        for t in range(steps):
            if t % REPLAN_EVERY == 0:
                goal_body = goal_in_body(info["goal"], info["position"], info["quaternion"])
                commands, best = controller.act(obs, goal_body, np.asarray(info["dvl_valid"], bool))
                commands = np.where(done[:, None], 0.0, commands)  # finished episodes idle
                replans.append(t)
                chosen.append(best)
            observe = render_images and (t + 1) % REPLAN_EVERY == 0 and t + 1 < steps
            obs, _, terminated, truncated, info = env.step(commands, observe=observe)
            commands_log.append(commands.copy())
            position.append(np.asarray(info["position"], np.float64))
            quaternion.append(np.asarray(info["quaternion"], np.float64))
            clearance.append(np.asarray(info["min_clearance"], np.float64))
            dvl_valid.append(np.asarray(info["dvl_valid"], bool))
            times.append(np.asarray(info["time"], np.float64))
            distance.append(np.asarray(info["distance_to_goal"], np.float64))
            collision.append(np.asarray(info["collision"], bool))
            done |= np.asarray(terminated, bool) | np.asarray(truncated, bool)
            if on_step is not None:
                on_step()
        goal = np.asarray(info["goal"], np.float64)
    finally:
        close = getattr(env, "close", None)
        if close is not None:
            close()
    wall = (time.perf_counter() - start) / n
    stacked = {name: np.stack(values, axis=1) for name, values in (
        ("position", position), ("quaternion", quaternion), ("clearance", clearance),
        ("dvl_valid", dvl_valid), ("time", times), ("distance", distance), ("collision", collision),
        ("commands", commands_log), ("chosen_candidate", chosen))}
    results = []
    for i, scenario in enumerate(scenarios):
        trajectory = {name: values[i] for name, values in stacked.items()}
        trajectory.update(goal=goal[i], replan_steps=np.asarray(replans), initial_observation_digest=np.asarray(digests[i]),
                          scenario_json=np.asarray(json.dumps(scenario.to_dict())))
        metrics = episode_metrics(trajectory["distance"], trajectory["clearance"], trajectory["collision"],
                                  trajectory["commands"])
        metrics["wall_time"] = wall
        results.append(EpisodeResult(scenario, metrics, trajectory))
    return results


# ------------------------------------------------------------------------------ storage
def controller_fingerprint(spec: ControllerSpec) -> dict[str, Any]:
    """What identifies a controller's results: method, seed and a SHA-256 of each checkpoint's
    config and metrics (they differ between trainings), so a resume never mixes two models."""
    checkpoints = {}
    for directory in spec.checkpoints:
        digest = hashlib.sha256()
        for name in ("config.json", "metrics.json"):
            file = Path(directory) / name
            digest.update(file.read_bytes() if file.is_file() else b"")
        checkpoints[Path(directory).name] = digest.hexdigest()
    return {"method": spec.method, "seed": spec.seed, "checkpoints": checkpoints}


class ShardStore:
    """Per-(controller, scenario) shards under ``out_dir/shards``, plus each controller's fingerprint."""

    def __init__(self, out_dir: Path) -> None:
        self.root = Path(out_dir) / "shards"

    def _controller_file(self, spec: ControllerSpec) -> Path:
        return self.root / spec.method / f"seed{spec.seed}" / "controller.json"

    def check_controller(self, spec: ControllerSpec, fingerprint: dict[str, Any]) -> None:
        """ValueError if this controller's finished shards came from other checkpoints."""
        path = self._controller_file(spec)
        if path.is_file() and json.loads(path.read_text()) != fingerprint:
            raise ValueError(f"{path.parent} holds results of other {spec.label} checkpoints; "
                             "use another --out directory")

    def write_controller(self, spec: ControllerSpec, fingerprint: dict[str, Any]) -> None:
        path = self._controller_file(spec)
        if not path.is_file():
            _atomic_write(path, lambda tmp: tmp.write_text(json.dumps(fingerprint, indent=1)))

    def path(self, spec: ControllerSpec, scenario_id: str, suffix: str) -> Path:
        # Appended, not Path.with_suffix: scenario ids contain dots ("j0.10").
        return self.root / spec.method / f"seed{spec.seed}" / f"{shard_name(scenario_id)}{suffix}"

    def is_done(self, spec: ControllerSpec, scenario_id: str) -> bool:
        return self.path(spec, scenario_id, ".parquet").is_file()

    def write(self, spec: ControllerSpec, row: dict[str, Any], trajectory: dict[str, np.ndarray]) -> None:
        import pandas as pd

        def write_npz(tmp: Path) -> None:
            with tmp.open("wb") as handle:
                np.savez_compressed(handle, **trajectory)

        _atomic_write(self.path(spec, row["scenario_id"], ".npz"), write_npz)
        frame = pd.DataFrame([row], columns=list(RECORD_COLUMNS))
        _atomic_write(self.path(spec, row["scenario_id"], ".parquet"), lambda tmp: frame.to_parquet(tmp, index=False))

    def rows(self, specs: Sequence[ControllerSpec], scenario_ids: Sequence[str]):
        import pandas as pd

        frames = [pd.read_parquet(self.path(spec, sid, ".parquet"))
                  for spec in specs for sid in scenario_ids if self.is_done(spec, sid)]
        if not frames:
            return pd.DataFrame(columns=list(RECORD_COLUMNS))
        return pd.concat(frames, ignore_index=True)


def load_trajectory(out_dir: str | Path, method: str, seed: int, scenario_id: str) -> dict[str, np.ndarray]:
    """The saved trajectory of one episode (arrays as written by :func:`run_episodes`)."""
    path = Path(out_dir) / "shards" / method / f"seed{seed}" / f"{shard_name(scenario_id)}.npz"
    if not path.is_file():
        raise ValueError(f"no trajectory for {method}/seed{seed} on {scenario_id} in {out_dir}")
    with np.load(path) as data:
        return {key: data[key] for key in data.files}


# ------------------------------------------------------------------------------ the study
def parse_image_size(text: str) -> tuple[int, int]:
    """``"HxW"`` -> (H, W) positive ints; ValueError otherwise."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"image size {text!r} must look like HxW, e.g. 96x128") from None
    if h <= 0 or w <= 0:
        raise ValueError(f"image size {text!r} must be positive")
    return h, w


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"11,22,33"`` -> (11, 22, 33); ValueError for anything else or duplicates."""
    try:
        seeds = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"seeds {text!r} must be comma-separated integers, e.g. 11,22,33") from None
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds {text!r} repeat a seed")
    return seeds


def _check_manifest(out_dir: Path, manifest: dict[str, Any]) -> None:
    path = out_dir / "study.json"
    if path.is_file():
        existing = json.loads(path.read_text())
        if existing != manifest:
            raise ValueError(f"{out_dir} holds a different run ({existing}); asked for {manifest}. "
                             "Use another --out directory.")


def run_study(models_dir: str | Path | None, study: str, out_dir: str | Path, replicates: int = 5,
              image_size: tuple[int, int] | None = None, scenarios: Sequence | None = None,
              methods: Sequence[str] | None = None, seeds: Sequence[int] = TRAINING_SEEDS,
              batch_size: int | None = None, progress: bool = True, torch_threads: int | None = None,
              workers: int = 1):
    """Run (or resume) a closed-loop study and return its episode table (pandas DataFrame).

    Args:
        models_dir: directory with ``<method>/seed<S>/`` checkpoint dirs.
        study: ``"ensemble"`` (3-seed ensembles, seed -1) or ``"seedwise"`` (one checkpoint per seed).
        out_dir: results directory (layout in the module docstring).
        replicates: replicates of the 24-cell factorial design (ignored if ``scenarios`` is given).
        image_size: (H, W) rendered by the simulator; default the models' size, or 96x128.
        scenarios: override the factorial scenarios (factorial ids required), e.g. shortened ones.
        methods: run only these controllers of the study.
        seeds: training seeds (default 11, 22, 33).
        batch_size: environments per lockstep batch (default: all scenarios); batches are fixed chunks
            of ``scenarios`` and the unit of recomputation on resume.
        progress: show a rich progress bar.
        torch_threads: ``torch.set_num_threads`` for inference (default: leave as is; 1 per worker
            process when ``workers > 1``).
        workers: processes running (controller, batch) units in parallel (spawned, each with its own
            simulator and models). A unit's rows do not depend on which process ran it, so the
            results equal a serial run with the same ``batch_size`` and torch threads per process.

    Bad input (unknown study or method, missing models dir/checkpoints, a checkpoint that cannot
    drive the planner, a conflicting ``out_dir``) raises ValueError before anything is written.
    """
    import torch

    from aquajepa.control.candidates import PrimitiveBasis
    from aquajepa.sim import SensorConfig, factorial_scenarios

    specs = study_controllers(models_dir, study, seeds, methods)
    if batch_size is not None and batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    if int(workers) < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    scenarios = list(scenarios) if scenarios is not None else factorial_scenarios(replicates)
    if not scenarios:
        raise ValueError("no scenarios to run")
    ids = [s.scenario_id for s in scenarios]
    if len(set(ids)) != len(ids):
        raise ValueError("scenario ids must be unique")
    factors = {s.scenario_id: scenario_factors(s) for s in scenarios}
    if torch_threads is not None:
        torch.set_num_threads(int(torch_threads))
    models = {c: load_checked_model(c, s.method) for s in specs for c in s.checkpoints}
    sizes = {tuple(m.image_size) for m in models.values()}
    if image_size is None:
        image_size = sizes.pop() if len(sizes) == 1 else DEFAULT_IMAGE_SIZE
    image_size = (int(image_size[0]), int(image_size[1]))
    out_dir = Path(out_dir)
    manifest = {"study": study, "image_size": list(image_size), "scenario_ids": ids}
    _check_manifest(out_dir, manifest)
    store = ShardStore(out_dir)
    fingerprints = {spec: controller_fingerprint(spec) for spec in specs}
    for spec, fingerprint in fingerprints.items():
        store.check_controller(spec, fingerprint)
    sensors = SensorConfig(image_height=image_size[0], image_width=image_size[1])
    basis = PrimitiveBasis.from_allocation()
    out_dir.mkdir(parents=True, exist_ok=True)
    _atomic_write(out_dir / "study.json", lambda tmp: tmp.write_text(json.dumps(manifest, indent=1)))
    for spec, fingerprint in fingerprints.items():
        store.write_controller(spec, fingerprint)

    # Batches are fixed chunks of the scenario list, and a chunk that lost any episode is rerun
    # whole: batched (bf16) inference then never depends on which episodes a killed run had
    # finished, so a resumed study is bit-identical to an uninterrupted one. Only missing shards
    # are written.
    plan = []
    size = batch_size or len(scenarios)
    for spec in specs:
        chunks = [scenarios[i:i + size] for i in range(0, len(scenarios), size)]
        plan += [(spec, chunk) for chunk in chunks
                 if any(not store.is_done(spec, s.scenario_id) for s in chunk)]
    from aquajepa.sim import CONTROL_DT

    total = sum(int(round(batch[0].duration / CONTROL_DT)) for _, batch in plan)
    with _progress(progress) as bar:
        task = bar.add_task(f"{study} study", total=max(total, 1))
        if int(workers) > 1 and len(plan) > 1:
            _run_plan_in_workers(plan, int(workers), torch_threads, study, factors, sensors, out_dir,
                                 lambda steps: bar.advance(task, steps))
        else:
            for spec, batch in plan:
                bar.update(task, description=f"{study}: {spec.label} x {len(batch)}")
                controller = build_controller(spec, models, basis)
                run_and_store_batch(controller, spec, batch, sensors, store, study, factors,
                                    on_step=lambda: bar.advance(task))
    table = store.rows([ControllerSpec(m, s) for m, s in controller_keys(study, seeds)], ids)
    _atomic_write(out_dir / "episodes.parquet", lambda tmp: table.to_parquet(tmp, index=False))
    return table


def run_and_store_batch(controller, spec: ControllerSpec, batch: Sequence, sensors, store: ShardStore,
                        study: str, factors: dict[str, dict[str, Any]],
                        on_step: Callable[[], None] | None = None) -> None:
    """Run one (controller, batch) unit and write the shards of its episodes that are not done yet."""
    for result in run_episodes(controller, batch, sensors, on_step=on_step, skip_unused_images=True):
        sid = result.scenario.scenario_id
        if store.is_done(spec, sid):
            continue
        row = {"study": study, "method": spec.method, "seed": spec.seed, "scenario_id": sid,
               **factors[sid], **result.metrics}
        store.write(spec, row, result.trajectory)


PROGRESS_EVERY = 10  # steps a worker batches into one progress message


def _worker_unit(spec: ControllerSpec, batch: Sequence, threads: int, study: str,
                 factors: dict[str, dict[str, Any]], sensors, out_dir: Path, queue) -> int:
    """One (controller, batch) unit inside a worker process: load, run, write its shards.

    Returns the number of steps it ran; progress goes to ``queue`` in blocks of PROGRESS_EVERY.
    """
    import torch

    from aquajepa.control.candidates import PrimitiveBasis

    torch.set_num_threads(threads)
    models = {c: load_checked_model(c, spec.method) for c in spec.checkpoints}
    controller = build_controller(spec, models, PrimitiveBasis.from_allocation())
    pending = [0]

    def on_step() -> None:
        pending[0] += 1
        if pending[0] == PROGRESS_EVERY:
            queue.put(pending[0])
            pending[0] = 0

    run_and_store_batch(controller, spec, batch, sensors, ShardStore(out_dir), study, factors, on_step)
    if pending[0]:
        queue.put(pending[0])
    return len(batch)


def _run_plan_in_workers(plan: Sequence, workers: int, torch_threads: int | None, study: str,
                         factors: dict[str, dict[str, Any]], sensors, out_dir: Path,
                         advance: Callable[[int], None]) -> None:
    """Run the (controller, batch) units of ``plan`` in ``workers`` spawned processes, in plan order.

    Each unit is whole (same environments, same inference batch) wherever it runs, so the rows
    equal a serial run's. The first failing unit cancels the rest and its error is raised.
    """
    import multiprocessing
    import queue as queue_module
    from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait

    context = multiprocessing.get_context("spawn")  # no forked copy of torch/OpenGL state
    threads = int(torch_threads) if torch_threads is not None else 1
    with context.Manager() as manager, ProcessPoolExecutor(min(workers, len(plan)), mp_context=context) as pool:
        progress = manager.Queue()
        futures = [pool.submit(_worker_unit, spec, list(batch), threads, study,
                               {s.scenario_id: factors[s.scenario_id] for s in batch}, sensors, out_dir, progress)
                   for spec, batch in plan]

        def drain() -> None:
            while True:
                try:
                    advance(progress.get_nowait())
                except queue_module.Empty:
                    return

        try:
            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=0.5, return_when=FIRST_EXCEPTION)
                drain()
                for future in done:
                    future.result()  # re-raise a worker's error here
        except BaseException:
            for future in futures:
                future.cancel()
            raise
        drain()


class _NoProgress:
    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        return None

    def add_task(self, *args, **kwargs) -> int:
        return 0

    def update(self, *args, **kwargs) -> None:
        return None

    def advance(self, *args, **kwargs) -> None:
        return None


def _progress(enabled: bool):
    if not enabled:
        return _NoProgress()
    from aquajepa.progress import count_bar

    return count_bar("{task.description}")


def study_size(study: str, replicates: int = 5, seeds: Sequence[int] = TRAINING_SEEDS) -> int:
    """Number of closed-loop runs: 720 (ensemble) or 2,160 (seed-wise) at 5 replicates."""
    if study not in STUDIES:
        raise ValueError(f"unknown study {study!r}; choose one of {', '.join(STUDIES)}")
    per_controller = 24 * replicates
    count = len(STUDIES[study]) * (1 if study == "ensemble" else len(seeds))
    return int(math.prod((count, per_controller)))
