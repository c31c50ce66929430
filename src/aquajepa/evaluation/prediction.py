"""Held-out five-step prediction metrics per method, seed and sensor condition (SPEC section 7,
Tables II-III): the metrics of :mod:`aquajepa.train.metrics` over a test split, for many checkpoints
in one pass over the data."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from aquajepa.train.batches import WindowSource
from aquajepa.train.metrics import CONDITIONS, METRIC_COLUMNS, PredictionAccumulator

__all__ = ["CONDITIONS", "METRIC_COLUMNS", "evaluate_prediction", "summarize_prediction"]


def evaluate_prediction(checkpoint_dirs: Sequence[str | Path], test_dataset: WindowSource,
                        conditions: Sequence[str] = CONDITIONS, batch_size: int = 128,
                        amp: bool = True, device: str = "cpu"):
    """Evaluate every checkpoint under every condition in one pass over ``test_dataset``.

    Returns a pandas DataFrame with one row per (method, seed, condition): columns ``method``,
    ``seed``, ``condition``, ``METRIC_COLUMNS``, ``n_windows``, ``n_active``.
    """
    import pandas as pd

    from aquajepa.train.batches import iterate_batches
    from aquajepa.train.checkpoint import load_world_model

    if not checkpoint_dirs:
        raise ValueError("evaluate_prediction: no checkpoint directories given")
    unknown = [c for c in conditions if c not in CONDITIONS]
    if unknown:
        raise ValueError(f"unknown condition(s) {unknown}; known: {', '.join(CONDITIONS)}")
    models = [load_world_model(d, device=device) for d in checkpoint_dirs]
    sample = test_dataset[0]
    data_size = tuple(sample["camera"].shape[-2:])
    for model, directory in zip(models, checkpoint_dirs, strict=True):
        if model.image_size != data_size:
            raise ValueError(f"checkpoint {directory} expects images {model.image_size}, "
                             f"the test data has {data_size}")
    accumulators = [[PredictionAccumulator() for _ in conditions] for _ in models]
    for batch in iterate_batches(test_dataset, batch_size):
        batch = {k: v.to(device) for k, v in batch.items()}
        for model, per_condition in zip(models, accumulators, strict=True):
            for condition, accumulator in zip(conditions, per_condition, strict=True):
                accumulator.update(model, batch, condition, amp)
    rows = []
    for model, per_condition in zip(models, accumulators, strict=True):
        for condition, accumulator in zip(conditions, per_condition, strict=True):
            metrics = accumulator.result()
            rows.append({"method": model.method, "seed": model.seed, "condition": condition,
                         **{k: metrics[k] for k in METRIC_COLUMNS},
                         "n_windows": int(metrics["n_windows"]), "n_active": int(metrics["n_active"])})
    return pd.DataFrame(rows)


def summarize_prediction(results):
    """Mean and sample std across seeds per (method, condition) of ``evaluate_prediction``'s frame.

    Columns: ``method``, ``condition``, ``n_seeds``, then ``<metric>_mean`` and ``<metric>_std``.
    """
    grouped = results.groupby(["method", "condition"], sort=False)
    summary = grouped[list(METRIC_COLUMNS)].agg(["mean", "std"])
    summary.columns = [f"{metric}_{stat}" for metric, stat in summary.columns]
    summary.insert(0, "n_seeds", grouped["seed"].nunique())
    return summary.reset_index()
