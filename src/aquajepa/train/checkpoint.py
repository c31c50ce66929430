"""Checkpoint directories: ``model.safetensors`` + ``config.json`` + ``metrics.json``.

``config.json`` carries ``schema_version``; a checkpoint of another version is refused with a
clear error. Every file is written to a temporary name and renamed into place, so a killed run
never leaves a half-written file.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from aquajepa.atomic import atomic_write, atomic_write_json
from aquajepa.models.registry import MethodConfig
from aquajepa.models.world_model import WorldModel

SCHEMA_VERSION = 1
CHECKPOINT_KIND = "aquajepa-world-model"
MODEL_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.json"


class CheckpointError(ValueError):
    """A checkpoint directory is missing, incomplete, or of another schema version."""


def model_config(model: WorldModel, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The JSON config describing ``model`` (everything needed to rebuild it)."""
    return {
        "kind": CHECKPOINT_KIND,
        "schema_version": SCHEMA_VERSION,
        "method": model.method,
        "seed": model.seed,
        "image_size": list(model.image_size),
        "horizon": model.horizon,
        "proprio_mean": model.proprio_mean.tolist(),
        "proprio_std": (1.0 / model.proprio_inv_std).tolist(),
        "method_config": model.config.to_dict(),
        **(dict(extra) if extra else {}),
    }


def save_checkpoint(model: WorldModel, directory: str | Path, metrics: Mapping[str, Any],
                    extra_config: Mapping[str, Any] | None = None,
                    state_dict: Mapping[str, torch.Tensor] | None = None) -> Path:
    """Write ``model`` (or ``state_dict`` for it) as a checkpoint directory; returns the directory.

    The weights go first and ``config.json`` last, so a directory with a config always has the
    weights that config describes.
    """
    from safetensors.torch import save_file

    directory = Path(directory)
    tensors = {k: v.detach().to("cpu", torch.float32).contiguous()
               for k, v in (state_dict if state_dict is not None else model.state_dict()).items()}
    atomic_write(directory / MODEL_FILE, lambda tmp: save_file(tensors, str(tmp),
                                                               metadata={"schema_version": str(SCHEMA_VERSION)}))
    atomic_write_json(directory / METRICS_FILE, dict(metrics), sort_keys=True)
    atomic_write_json(directory / CONFIG_FILE, model_config(model, extra_config), sort_keys=True)
    return directory


def read_config(directory: str | Path) -> dict[str, Any]:
    """``config.json`` of a checkpoint directory, checked for kind and schema version."""
    directory = Path(directory)
    path = directory / CONFIG_FILE
    if not path.is_file():
        raise CheckpointError(f"checkpoint {directory}: {CONFIG_FILE} not found")
    try:
        config = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise CheckpointError(f"checkpoint {path}: not valid JSON ({error})") from None
    version = config.get("schema_version")
    if version != SCHEMA_VERSION:
        raise CheckpointError(f"checkpoint {directory} has schema_version {version!r}; this aquajepa reads "
                              f"schema_version {SCHEMA_VERSION} (retrain or convert the checkpoint)")
    if config.get("kind") != CHECKPOINT_KIND:
        raise CheckpointError(f"checkpoint {path}: kind {config.get('kind')!r} is not {CHECKPOINT_KIND!r}")
    return config


def build_model(config: Mapping[str, Any]) -> WorldModel:
    """An untrained ``WorldModel`` with the architecture and normalization of ``config``."""
    try:
        method = MethodConfig.from_dict(config["method_config"])
        return WorldModel(method, tuple(config["image_size"]), torch.tensor(config["proprio_mean"]),
                          torch.tensor(config["proprio_std"]), horizon=int(config["horizon"]),
                          seed=int(config["seed"]))
    except KeyError as error:
        raise CheckpointError(f"checkpoint config lacks field {error}") from None


def load_world_model(checkpoint_dir: str | Path, device: str | torch.device = "cpu") -> WorldModel:
    """Load a checkpoint directory into a ``WorldModel`` in eval mode on ``device``."""
    from safetensors.torch import load_file

    directory = Path(checkpoint_dir)
    config = read_config(directory)
    weights = directory / MODEL_FILE
    if not weights.is_file():
        raise CheckpointError(f"checkpoint {directory}: {MODEL_FILE} not found")
    model = build_model(config)
    state = load_file(str(weights))
    missing, unexpected = model.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise CheckpointError(f"checkpoint {weights}: weights do not match method {config['method']!r} "
                              f"(missing {missing[:5]}, unexpected {unexpected[:5]})")
    return model.to(device).eval()


def read_metrics(checkpoint_dir: str | Path) -> dict[str, Any]:
    """``metrics.json`` of a checkpoint directory."""
    path = Path(checkpoint_dir) / METRICS_FILE
    if not path.is_file():
        raise CheckpointError(f"checkpoint {checkpoint_dir}: {METRICS_FILE} not found")
    return json.loads(path.read_text())
