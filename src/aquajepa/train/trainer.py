"""Training loop: AdamW, bf16 autocast, EMA target, per-epoch validation, checkpoint selection, resume.

Run layout under ``out_dir`` (itself a checkpoint directory for ``load_world_model``):
``model.safetensors``/``config.json`` = the selected (best validation) epoch, ``metrics.json`` =
its validation metrics plus the per-epoch history, ``last/state.pt`` = everything needed to resume
after the last completed epoch. All files are written to a temporary name and renamed.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from aquajepa.atomic import atomic_write, atomic_write_json, remove_torn_temporaries
from aquajepa.models import registry
from aquajepa.models.world_model import WorldModel
from aquajepa.progress import count_bar
from aquajepa.train.batches import WindowSource, iterate_batches, num_batches
from aquajepa.train.checkpoint import METRICS_FILE, SCHEMA_VERSION, save_checkpoint
from aquajepa.train.config import TrainConfig
from aquajepa.train.metrics import prediction_metrics
from aquajepa.train.objective import training_losses

STATE_FILE = Path("last") / "state.pt"

# Checkpoint-selection composite for JEPA variants (docs/training.md), lower is better:
#   score = MAE_v / MAE_zero + RANK_WEIGHT (1 - rank)
#           + [rank < RANK_FLOOR] (RANK_STEP + RANK_SLOPE (RANK_FLOOR - rank))
#           + [gap < 0] (GAP_STEP + GAP_SLOPE |gap|)
# MAE_zero (the validation MAE of predicting no velocity change) makes the velocity term unitless.
RANK_FLOOR = 0.55
RANK_WEIGHT = 0.5
RANK_STEP = 0.5
RANK_SLOPE = 2.0
GAP_STEP = 0.5
GAP_SLOPE = 50.0


class NonFiniteLossError(RuntimeError):
    """Training produced a NaN or infinite loss; the last good checkpoint is left in place."""


def selection_score(metrics: Mapping[str, float], rule: str) -> float:
    """Validation score of one epoch, lower is better.

    ``rule == "velocity"``: the velocity MAE (m/s). ``rule == "composite"``: the JEPA composite
    above, from ``velocity_mae``, ``zero_velocity_mae``, ``action_rank`` and ``no_action_gap``.
    A missing rank/gap (no window with non-negligible commands) counts as chance (0.5 / 0.0).
    """
    velocity = metrics["velocity_mae"]
    if not math.isfinite(velocity):
        return math.inf
    if rule == "velocity":
        return velocity
    if rule != "composite":
        raise ValueError(f"unknown selection rule {rule!r}")
    zero = metrics.get("zero_velocity_mae", math.nan)
    relative = velocity / zero if math.isfinite(zero) and zero > 0 else velocity
    rank = metrics.get("action_rank", math.nan)
    rank = rank if math.isfinite(rank) else 0.5
    gap = metrics.get("no_action_gap", math.nan)
    gap = gap if math.isfinite(gap) else 0.0
    score = relative + RANK_WEIGHT * (1.0 - rank)
    if rank < RANK_FLOOR:
        score += RANK_STEP + RANK_SLOPE * (RANK_FLOOR - rank)
    if gap < 0:
        score += GAP_STEP + GAP_SLOPE * (-gap)
    return score


def derive_seed(seed: int, epoch: int, stream: int) -> int:
    """A distinct, reproducible RNG seed per (training seed, epoch, stream); resume-safe."""
    return (seed * 1_000_003 + epoch * 7_919 + stream * 104_729) % (2**63 - 1)


def make_optimizer(model: WorldModel, learning_rate: float, weight_decay: float) -> torch.optim.Optimizer:
    """AdamW over the trainable parameters; the fused kernel (one op for all tensors) where available."""
    params = [p for p in model.parameters() if p.requires_grad]
    try:
        return torch.optim.AdamW(params, lr=learning_rate, weight_decay=weight_decay, fused=True)
    except (RuntimeError, TypeError):
        return torch.optim.AdamW(params, lr=learning_rate, weight_decay=weight_decay, foreach=True)


def dataset_image_size(dataset: WindowSource) -> tuple[int, int]:
    """(H, W) of a window dataset's camera images (from its first item)."""
    if len(dataset) == 0:
        raise ValueError("dataset is empty")
    camera = dataset[0]["camera"]
    return int(camera.shape[-2]), int(camera.shape[-1])


def dataset_horizon(dataset: WindowSource) -> int:
    """K, the number of commands per window (``actions`` is (K, 8)) of a window dataset."""
    if len(dataset) == 0:
        raise ValueError("dataset is empty")
    return int(dataset[0]["actions"].shape[0])


def dataset_normalization(dataset: WindowSource) -> tuple[torch.Tensor, torch.Tensor]:
    """``proprio_mean``/``proprio_std`` (15,) of a window dataset; a clear error if absent."""
    try:
        mean, std = dataset.proprio_mean, dataset.proprio_std  # type: ignore[attr-defined]
    except AttributeError:
        raise ValueError("the training dataset must provide proprio_mean and proprio_std (15,)") from None
    return torch.as_tensor(mean, dtype=torch.float32), torch.as_tensor(std, dtype=torch.float32)


def _to_device(batch: Mapping[str, torch.Tensor], device: torch.device) -> dict[str, torch.Tensor]:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


def train_epoch(model: WorldModel, optimizer: torch.optim.Optimizer, loader: Iterable,
                device: torch.device, amp: bool, generator: torch.Generator,
                on_step=None, context: str = "") -> dict[str, float]:
    """One pass over ``loader``; returns the mean of every loss term. Raises NonFiniteLossError
    before any parameter update with a non-finite loss."""
    model.train()
    sums: dict[str, torch.Tensor] = {}
    steps = 0
    for step, batch in enumerate(loader):
        batch = _to_device(batch, device)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
            terms = training_losses(model, batch, generator)
        loss = terms["total"]
        value = float(loss.detach())
        if not math.isfinite(value):
            bad = [k for k, v in terms.items() if not torch.isfinite(v).all()]
            raise NonFiniteLossError(f"non-finite training loss ({value}) at {context} step {step} in term(s) "
                                     f"{bad}; stopped before the update, the last good checkpoint is kept")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        model.update_target()
        for k, v in terms.items():
            sums[k] = sums.get(k, 0.0) + v.detach()
        steps += 1
        if on_step is not None:
            on_step(value)
    return {k: float(v) / max(steps, 1) for k, v in sums.items()}


def train_method(method: str, seed: int, train_dataset: WindowSource,
                 val_dataset: WindowSource, out_dir: str | Path, recipe: TrainConfig = TrainConfig(),
                 device: str = "cpu", resume: bool = True, progress: bool = True,
                 num_threads: int | None = None) -> Path:
    """Train one method with one seed by ``recipe``; returns ``out_dir``, the selected checkpoint directory.

    Datasets yield window dicts (docs/interfaces.md); ``train_dataset`` provides the proprio
    normalization. With ``resume`` an interrupted run continues after its last completed epoch and
    produces the same result as an uninterrupted one; a finished run returns immediately.
    Raises NonFiniteLossError (keeping the last good checkpoint) on a NaN/inf loss.
    """
    config = registry.get(method)
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    device_t = torch.device(device)
    out_dir = Path(out_dir)
    image_size = dataset_image_size(train_dataset)
    if dataset_image_size(val_dataset) != image_size:
        raise ValueError(f"validation images {dataset_image_size(val_dataset)} differ from training {image_size}")
    # The checkpoint records the horizon the windows really have (a planner checks it on load).
    horizon = dataset_horizon(train_dataset)
    if dataset_horizon(val_dataset) != horizon:
        raise ValueError(f"validation windows have horizon {dataset_horizon(val_dataset)}, training {horizon}")
    mean, std = dataset_normalization(train_dataset)

    torch.manual_seed(seed)
    model = WorldModel(config, image_size, mean, std, horizon=horizon, seed=seed).to(device_t)
    optimizer = make_optimizer(model, recipe.learning_rate, recipe.weight_decay)
    run_info = {"method": method, "seed": seed, "image_size": list(image_size), "horizon": horizon,
                "schema_version": SCHEMA_VERSION}
    extra_config = {"train": asdict(recipe), "torch_version": torch.__version__}

    history: list[dict[str, Any]] = []
    best: dict[str, Any] | None = None
    start_epoch = 0
    state_path = out_dir / STATE_FILE
    if out_dir.is_dir():
        remove_torn_temporaries(out_dir)  # torn writes of a killed run
    if resume and state_path.is_file():
        state = torch.load(state_path, map_location=device_t, weights_only=False)
        mismatched = {k: (state["run"].get(k), v) for k, v in run_info.items() if state["run"].get(k) != v}
        if mismatched:
            raise ValueError(f"cannot resume {state_path}: (saved, requested) differ for {mismatched}; "
                             "use another --out or resume=False")
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        history, best, start_epoch = state["history"], state["best"], state["epoch"]
        if best is not None:  # rewrite the selected checkpoint: repairs a write torn by a kill
            save_checkpoint(model, out_dir, _metrics_document(best, history, config.selection),
                            {**extra_config, "epoch": best["epoch"]}, state_dict=best["model"])

    drop_last = len(train_dataset) > recipe.batch_size
    steps_per_epoch = num_batches(len(train_dataset), recipe.batch_size, drop_last)
    with count_bar("[bold]{task.description}", "loss {task.fields[loss]}", enabled=progress) as bar:
        for epoch in range(start_epoch, recipe.epochs):
            # Batches are gathered in this thread: a reader thread next to torch's two OpenMP
            # workers oversubscribes a 2-core machine and was 4x slower when measured.
            loader = iterate_batches(
                train_dataset, recipe.batch_size, shuffle=True, drop_last=drop_last, num_workers=recipe.num_workers,
                generator=torch.Generator().manual_seed(derive_seed(seed, epoch, 0)))
            dropout_rng = torch.Generator(device=device_t).manual_seed(derive_seed(seed, epoch, 1))
            task = bar.add_task(f"{method} s{seed} epoch {epoch + 1}/{recipe.epochs}", total=steps_per_epoch,
                                loss="-")
            train_terms = train_epoch(
                model, optimizer, loader, device_t, recipe.amp, dropout_rng,
                on_step=lambda v, task=task: bar.update(task, advance=1, loss=f"{v:.4f}"),
                context=f"{method} seed {seed} epoch {epoch + 1}")
            model.eval()
            val_batches = iterate_batches(val_dataset, recipe.eval_batch_size)
            val = prediction_metrics(model, (_to_device(b, device_t) for b in val_batches), amp=recipe.amp)
            score = selection_score(val, config.selection)
            history.append({"epoch": epoch + 1, "train": train_terms, "validation": val, "score": score})
            bar.update(task, loss=f"{train_terms['total']:.4f} val v-mae {val['velocity_mae']:.4f} "
                                  f"rank {val['action_rank']:.2f}")
            if best is None or score < best["score"]:
                best = {"epoch": epoch + 1, "score": score, "validation": val,
                        "model": {k: v.detach().clone() for k, v in model.state_dict().items()}}
                save_checkpoint(model, out_dir, _metrics_document(best, history, config.selection),
                                {**extra_config, "epoch": epoch + 1})
            else:
                atomic_write_json(out_dir / METRICS_FILE, _metrics_document(best, history, config.selection),
                                  sort_keys=True)
            state = {"run": run_info, "epoch": epoch + 1, "model": model.state_dict(),
                     "optimizer": optimizer.state_dict(), "history": history, "best": best}
            atomic_write(state_path, functools.partial(torch.save, state))
    if best is None:
        raise RuntimeError(f"{method} seed {seed}: no epoch completed (epochs={recipe.epochs})")
    return out_dir


def _metrics_document(best: Mapping[str, Any], history: list[dict[str, Any]], rule: str) -> dict[str, Any]:
    return {"selected_epoch": best["epoch"], "selection_rule": rule, "selection_score": best["score"],
            "validation": best["validation"], "history": history}
