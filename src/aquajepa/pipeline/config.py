"""Typed presets for ``aquajepa reproduce``: YAML files in ``configs/`` plus ``--set a.b=c`` overrides.

A preset is validated strictly (unknown keys, wrong types and inconsistent cross-references are
errors), and every error names the offending key, for example
``configs/quick.yaml: train.epochs: Input should be greater than 0``.
"""

from __future__ import annotations

import copy
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from aquajepa.benchmark.studies import REACTIVE, STUDIES
from aquajepa.facts import CONTROL_DT, EVALUATION_LAYOUTS, HORIZON, TRAINING_SEEDS
from aquajepa.models.image_size import MIN_IMAGE_HEIGHT, check_image_size
from aquajepa.models.registry import METHODS
from aquajepa.train.config import TrainConfig

RECIPE = TrainConfig()  # the training defaults of a preset


class PresetError(ValueError):
    """A preset file or override is invalid; the message names the file and the key."""


PositiveInt = Annotated[int, Field(gt=0)]
Seconds = Annotated[float, Field(gt=0)]


class _Section(BaseModel):
    # strict: a YAML string "6" is not silently an int; extra="forbid": a typo is an error;
    # allow_inf_nan=False: `.inf` or `.nan` (YAML floats) is no duration, rate or weight.
    model_config = ConfigDict(extra="forbid", strict=True, frozen=True, allow_inf_nan=False)


class Resources(_Section):
    """What one task of a stage asks the executor for (Ray resource names: CPU, GPU)."""

    cpus: Annotated[float, Field(gt=0)] = 1.0
    gpus: Annotated[float, Field(ge=0)] = 0.0


class DataConfig(_Section):
    """The collected corpus (SPEC section 4)."""

    # Split 80/10/10 by whole episode (the data store's rule: 150 -> 120/15/15); val and test need
    # at least one episode each, hence 3 or more.
    episodes: Annotated[int, Field(ge=3)] = 150
    duration: Seconds = 30.0  # s per episode
    # (H, W) pixels of camera and sonar images, collected and trained at this size: the bounds are
    # the models' (aquajepa.models.image_size, which also covers the collector's minimum of 8).
    image_size: Annotated[list[Annotated[int, Field(ge=MIN_IMAGE_HEIGHT)]], Field(min_length=2, max_length=2)] = [96, 128]
    seed: int = 0
    resources: Resources = Resources()  # the collector runs one simulator process per granted CPU

    @field_validator("image_size")
    @classmethod
    def _models_accept(cls, size: list[int]) -> list[int]:
        check_image_size(size)
        return size


class TrainSection(_Section):
    """Training runs: every method x every seed (SPEC section 5), by the shared recipe
    (:class:`aquajepa.train.config.TrainConfig`, whose defaults these are)."""

    methods: Annotated[list[str], Field(min_length=1)]
    seeds: Annotated[list[int], Field(min_length=1)] = list(TRAINING_SEEDS)
    epochs: PositiveInt = RECIPE.epochs
    batch_size: PositiveInt = RECIPE.batch_size
    learning_rate: Annotated[float, Field(gt=0)] = RECIPE.learning_rate
    weight_decay: Annotated[float, Field(ge=0)] = RECIPE.weight_decay
    horizon: PositiveInt = HORIZON
    resources: Resources = Resources()


class PredictionConfig(_Section):
    """Held-out prediction evaluation and sensor interventions (one task per method)."""

    enabled: bool = True
    methods: list[str] | None = None  # None: every trained method
    resources: Resources = Resources()


class StudyConfig(_Section):
    """One closed-loop study: its controllers and the training seeds it uses."""

    enabled: bool = True
    controllers: Annotated[list[str], Field(min_length=1)]
    # ensemble study: the seeds whose checkpoints form each ensemble; seed-wise: one run per seed.
    seeds: Annotated[list[int], Field(min_length=1)] = list(TRAINING_SEEDS)


class CalibrationConfig(_Section):
    """The benchmark's calibration study (docs/benchmark-calibration.md): non-learned diagnostic
    controllers on the same scenarios as the other studies, with no checkpoints and no training
    seeds; its table is the report's "Benchmark calibration" section, never the paper's tables."""

    enabled: bool = False
    controllers: Annotated[list[str], Field(min_length=1)] = list(STUDIES["calibration"])


class ClosedLoopConfig(_Section):
    """The factorial closed-loop benchmark (SPEC section 7) and how it is cut into tasks."""

    ensemble: StudyConfig
    seedwise: StudyConfig
    calibration: CalibrationConfig = CalibrationConfig()
    replicates: PositiveInt = 5
    duration: Seconds = 55.0  # s per episode
    layouts: Annotated[list[str], Field(min_length=1)] = list(EVALUATION_LAYOUTS)
    jerlov: Annotated[list[Annotated[float, Field(ge=0, le=1)]], Field(min_length=1)] = [0.10, 0.15, 0.20, 0.25]
    regimes: Annotated[list[Literal["nominal", "shifted"]], Field(min_length=1)] = ["nominal", "shifted"]
    # How planners run a chosen candidate between replans (docs/planner.md): the whole sequence,
    # or its first command held as the paper's text says.
    execution: Literal["sequence", "first"] = "sequence"
    # Each (study, controller[, seed]) is split into this many scenario shards, each one task.
    scenario_shards: PositiveInt = 1
    resources: Resources = Resources()


class ReportConfig(_Section):
    """The HTML report: paired bootstrap draws per interval and the bootstrap generator seed."""

    enabled: bool = True
    bootstrap_draws: PositiveInt = 10_000
    bootstrap_seed: int = 0
    resources: Resources = Resources()


class Preset(_Section):
    """A whole ``reproduce`` run. ``name`` is informative and not part of any artifact key."""

    name: str
    description: str = ""
    data: DataConfig = DataConfig()
    train: TrainSection
    prediction: PredictionConfig = PredictionConfig()
    closed_loop: ClosedLoopConfig
    report: ReportConfig = ReportConfig()

    @model_validator(mode="after")
    def _cross_references(self) -> Preset:
        _require_subset("train.methods", self.train.methods, METHODS, "a known method")
        _require_unique("train.methods", self.train.methods)
        _require_unique("train.seeds", self.train.seeds)
        if self.prediction.methods is not None:
            _require_subset("prediction.methods", self.prediction.methods, self.train.methods,
                            "in train.methods")
        trained_or_reactive = [*self.train.methods, REACTIVE]
        for study in ("ensemble", "seedwise"):
            cfg: StudyConfig = getattr(self.closed_loop, study)
            key = f"closed_loop.{study}"
            _require_subset(f"{key}.controllers", cfg.controllers, STUDIES[study],
                            f"a controller of the {study} study")
            _require_subset(f"{key}.controllers", cfg.controllers, trained_or_reactive,
                            "in train.methods (or 'reactive')")
            _require_unique(f"{key}.controllers", cfg.controllers)
            _require_subset(f"{key}.seeds", cfg.seeds, self.train.seeds, "in train.seeds")
            _require_unique(f"{key}.seeds", cfg.seeds)
        calibration = self.closed_loop.calibration.controllers
        _require_subset("closed_loop.calibration.controllers", calibration, STUDIES["calibration"],
                        "a controller of the calibration study")
        _require_unique("closed_loop.calibration.controllers", calibration)
        _require_subset("closed_loop.layouts", self.closed_loop.layouts, EVALUATION_LAYOUTS, "a known layout")
        for key, seconds in (("data.duration", self.data.duration), ("closed_loop.duration", self.closed_loop.duration)):
            ticks = seconds / CONTROL_DT
            if abs(ticks - round(ticks)) > 1e-6:
                raise ValueError(f"{key}: {seconds} s is not a whole number of {CONTROL_DT} s control steps")
        if self.train.horizon != HORIZON:
            raise ValueError(f"train.horizon: {self.train.horizon} is not supported; the planner's candidate library, "
                             f"its 2 Hz replanning and the five-step prediction tables are defined for "
                             f"{HORIZON} steps (SPEC section 6)")
        if self.data.duration / CONTROL_DT <= self.train.horizon:
            raise ValueError(f"data.duration: {self.data.duration} s holds no {self.train.horizon}-step window")
        if self.report.enabled and not (self.prediction.enabled or self.closed_loop.ensemble.enabled
                                        or self.closed_loop.seedwise.enabled):
            raise ValueError("report.enabled: the report needs prediction or a closed-loop study enabled")
        return self


def _require_subset(key: str, values: Iterable[Any], allowed: Iterable[Any], what: str) -> None:
    allowed = list(allowed)
    bad = [v for v in values if v not in allowed]
    if bad:
        raise ValueError(f"{key}: {bad[0]!r} is not {what}; allowed: {', '.join(map(str, allowed))}")


def _require_unique(key: str, values: list[Any]) -> None:
    duplicates = sorted({v for v in values if values.count(v) > 1}, key=str)
    if duplicates:
        raise ValueError(f"{key}: {duplicates[0]!r} is listed twice")


def configs_dir() -> Path:
    """Where named presets live: ``$AQUAJEPA_CONFIGS``, else ``./configs``, else the repository's."""
    env = os.environ.get("AQUAJEPA_CONFIGS")
    if env:
        return Path(env)
    local = Path.cwd() / "configs"
    if local.is_dir():
        return local
    return Path(__file__).resolve().parents[3] / "configs"


def preset_names() -> list[str]:
    """Names of the preset files in :func:`configs_dir`."""
    return sorted(p.stem for p in configs_dir().glob("*.yaml"))


def resolve_preset_path(name_or_path: str | os.PathLike[str]) -> Path:
    """A preset name (``quick``) or a path to a YAML file -> the file's path."""
    candidate = Path(name_or_path)
    if candidate.suffix in (".yaml", ".yml") or candidate.is_file():
        if not candidate.is_file():
            raise PresetError(f"preset file {candidate} does not exist")
        return candidate
    path = configs_dir() / f"{name_or_path}.yaml"
    if not path.is_file():
        raise PresetError(f"unknown preset {str(name_or_path)!r}; known: {', '.join(preset_names()) or 'none'} "
                          f"(in {configs_dir()})")
    return path


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"train.epochs=6"`` -> (["train", "epochs"], 6); the value is parsed as YAML (lists, bools, numbers)."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise PresetError(f"--set {text!r}: expected KEY=VALUE, for example train.epochs=6")
    parts = key.split(".")
    if any(not p for p in parts):
        raise PresetError(f"--set {text!r}: empty component in key {key!r}")
    try:
        value = yaml.safe_load(raw) if raw.strip() else None
    except yaml.YAMLError as exc:
        raise PresetError(f"--set {key}: cannot parse value {raw!r}: {exc}") from exc
    return parts, value


def apply_overrides(raw: Mapping[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Return a copy of the raw preset dict with each ``a.b=c`` override set (sections created as needed)."""
    result = copy.deepcopy(dict(raw))
    for text in overrides:
        parts, value = parse_override(text)
        node = result
        for depth, part in enumerate(parts[:-1]):
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                section = ".".join(parts[: depth + 1])
                raise PresetError(f"--set {'.'.join(parts)}: {section} is a value, not a section")
            node = child
        node[parts[-1]] = value
    return result


def format_validation_error(error: ValidationError, source: str) -> str:
    """One line per problem: ``source: dotted.key: message``."""
    lines = []
    for item in error.errors():
        key = ".".join(str(p) for p in item["loc"])
        message = item["msg"].removeprefix("Value error, ")
        # Cross-field validators already start their message with the key they check.
        lines.append(f"{source}: {key}: {message}" if key else f"{source}: {message}")
    return "\n".join(lines)


def validate_preset(raw: Mapping[str, Any], source: str = "preset") -> Preset:
    """Validate a raw preset dict; raise :class:`PresetError` naming every bad key."""
    if not isinstance(raw, Mapping):
        raise PresetError(f"{source}: the top level must be a mapping of sections, got {type(raw).__name__}")
    try:
        return Preset.model_validate(dict(raw))
    except ValidationError as exc:
        raise PresetError(format_validation_error(exc, source)) from None


def load_preset(name_or_path: str | os.PathLike[str], overrides: Iterable[str] = ()) -> Preset:
    """Read a preset by name or path, apply ``--set`` overrides, validate.

    Raises :class:`PresetError` for a missing file, bad YAML, an unknown key or a bad value, with a
    message naming the file and the key.
    """
    path = resolve_preset_path(name_or_path)
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise PresetError(f"{path}: not valid YAML: {exc}") from exc
    overrides = list(overrides)
    source = f"{path}" + (" with --set overrides" if overrides else "")
    if not isinstance(raw, Mapping):
        raise PresetError(f"{path}: the top level must be a mapping of sections")
    return validate_preset(apply_overrides(raw, overrides), source)


def preset_data(name_or_path: str | os.PathLike[str]) -> dict[str, Any]:
    """The data section of a preset for ``aquajepa collect --preset``: ``episodes``, ``duration`` (s),
    ``image_size`` (H, W) and ``seed``. Raises :class:`PresetError` like :func:`load_preset`."""
    data = load_preset(name_or_path).data
    return {"episodes": data.episodes, "duration": data.duration, "image_size": tuple(data.image_size),
            "seed": data.seed}
