"""Five-step prediction metrics and sensor interventions (SPEC section 7, Tables II-III).

Training selects its checkpoint with them on the validation split (:mod:`aquajepa.train.trainer`);
the evaluation stage reports them on the held-out test split (:mod:`aquajepa.evaluation.prediction`).

Metrics per (method, seed, condition):
- ``velocity_mae``: mean |dv_hat - dv| (m/s) over components and windows whose DVL was locked at
  t and t+K (the only windows with a measured velocity change).
- ``sonar_mae``: mean |s_hat - s| over the 32 profile bins and all windows.
- ``latent_cosine_error``: mean e(u) = 1 - cos(z_hat(u), z+) with z+ the method's stop-gradient
  target of the recorded (unintervened) future observation: the EMA encoder where the method has
  one, else its online encoder.
- ``action_rank``: over windows with non-negligible commands, the fraction where the executed
  sequence has lower latent error than the zero sequence (ties count one half).
- ``no_action_gap``: over the same windows, mean e(0) - e(u); positive = the executed commands
  explain the future better than doing nothing.
Interventions act on the current observation only: camera/sonar absent clear the mask bit (the
model then zeroes the input); DVL absent zeroes DVL velocity and altitude as the simulator does
during lost lock.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import torch

from aquajepa.facts import SENSOR_CONDITIONS
from aquajepa.models.world_model import WorldModel, zero_dvl
from aquajepa.train.objective import (
    active_commands,
    future_observation,
    latent_errors_for_alternatives,
    velocity_valid,
)

CONDITIONS = SENSOR_CONDITIONS
METRIC_COLUMNS = ("velocity_mae", "sonar_mae", "latent_cosine_error", "action_rank", "no_action_gap")


def apply_intervention(observation: Mapping[str, torch.Tensor], condition: str) -> dict[str, torch.Tensor]:
    """The current observation under one of ``CONDITIONS`` (a new dict; inputs untouched)."""
    if condition not in CONDITIONS:
        raise ValueError(f"unknown condition {condition!r}; known: {', '.join(CONDITIONS)}")
    out = {k: observation[k] for k in ("camera", "sonar", "proprio", "mask")}
    if condition in ("camera_absent", "sonar_absent", "camera_dvl_absent"):
        mask = out["mask"].clone()
        mask[:, 1 if condition == "sonar_absent" else 0] = 0.0
        out["mask"] = mask
    if condition in ("dvl_absent", "camera_dvl_absent"):
        out["proprio"] = zero_dvl(out["proprio"])
    return out


@dataclass
class PredictionAccumulator:
    """Running sums of the prediction metrics over batches (one model, one condition)."""

    velocity_abs: float = 0.0
    zero_velocity_abs: float = 0.0
    velocity_count: float = 0.0
    sonar_abs: float = 0.0
    sonar_count: int = 0
    latent_error: float = 0.0
    windows: int = 0
    rank_wins: float = 0.0
    gap: float = 0.0
    active: float = 0.0
    extra: dict[str, float] = field(default_factory=dict)

    @torch.inference_mode()
    def update(self, model: WorldModel, batch: Mapping[str, torch.Tensor], condition: str = "nominal",
               amp: bool = True) -> None:
        """Add one window batch (docs/interfaces.md) evaluated by ``model`` under ``condition``."""
        device_type = batch["proprio"].device.type
        with torch.autocast(device_type, dtype=torch.bfloat16, enabled=amp):
            z_target = model.target_latent(future_observation(batch))
            z = model.encode(apply_intervention(batch, condition)).z
            z_pred, (e_exec, e_zero) = latent_errors_for_alternatives(
                model, z, batch["actions"], batch["dt"], z_target, ("zero",))
            outputs = model.heads(z_pred)
        valid = velocity_valid(batch)
        target_dv = batch["target_dv"].float()
        self.velocity_abs += float(((outputs["dv"].float() - target_dv).abs().mean(-1) * valid).sum())
        self.zero_velocity_abs += float((target_dv.abs().mean(-1) * valid).sum())
        self.velocity_count += float(valid.sum())
        sonar_err = (outputs["sonar_profile"].float() - batch["target_sonar_profile"].float()).abs()
        self.sonar_abs += float(sonar_err.sum())
        self.sonar_count += sonar_err.numel()
        self.latent_error += float(e_exec.sum())
        self.windows += e_exec.shape[0]
        active = active_commands(batch["actions"])
        wins = (e_exec < e_zero).float() + 0.5 * (e_exec == e_zero).float()
        self.rank_wins += float((wins * active).sum())
        self.gap += float(((e_zero - e_exec) * active).sum())
        self.active += float(active.sum())

    def result(self) -> dict[str, float]:
        """Metric dict (``METRIC_COLUMNS`` plus ``zero_velocity_mae``, ``n_windows``, ``n_active``);
        a metric without any eligible window is NaN."""

        def ratio(total: float, count: float) -> float:
            return total / count if count > 0 else math.nan

        return {
            "velocity_mae": ratio(self.velocity_abs, self.velocity_count),
            "sonar_mae": ratio(self.sonar_abs, self.sonar_count),
            "latent_cosine_error": ratio(self.latent_error, self.windows),
            "action_rank": ratio(self.rank_wins, self.active),
            "no_action_gap": ratio(self.gap, self.active),
            "zero_velocity_mae": ratio(self.zero_velocity_abs, self.velocity_count),
            "n_windows": float(self.windows),
            "n_active": float(self.active),
        }


def prediction_metrics(model: WorldModel, batches: Iterable[Mapping[str, torch.Tensor]],
                       condition: str = "nominal", amp: bool = True) -> dict[str, float]:
    """Metrics of one model under one condition over an iterable of window batches."""
    accumulator = PredictionAccumulator()
    for batch in batches:
        accumulator.update(model, batch, condition, amp)
    return accumulator.result()
