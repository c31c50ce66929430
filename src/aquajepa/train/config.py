"""The training recipe, written once: the trainer runs it, the CLI and the pipeline's presets take their
defaults from it. Light on purpose (no torch): the preset validator imports it."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TrainConfig:
    """The shared recipe (SPEC section 5): AdamW with ``learning_rate`` and ``weight_decay``, batches of
    ``batch_size`` windows, bf16 autocast when ``amp``, validation in batches of ``eval_batch_size``.
    ``epochs`` comes from the preset (paper: 18); ``num_workers`` batch-gathering threads (0 = in the
    training thread)."""

    epochs: int = 18
    batch_size: int = 64
    learning_rate: float = 3e-4
    weight_decay: float = 1e-4
    amp: bool = True
    eval_batch_size: int = 128
    num_workers: int = 0

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "eval_batch_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrainConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.learning_rate <= 0 or self.weight_decay < 0 or self.num_workers < 0:
            raise ValueError(f"TrainConfig: invalid learning_rate/weight_decay/num_workers in {self}")
