"""The training objective: ``L = L_lat + L_vel + 0.5 L_sonar + 0.1 L_cm + 2.0 L_act`` (SPEC section 2).

Each term is a pure function of tensors so it can be tested alone; ``training_losses`` wires
them to a ``WorldModel`` and a window batch (docs/interfaces.md). Supervised methods use only
L_vel and L_sonar.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F

from aquajepa.models.registry import MethodConfig
from aquajepa.models.world_model import WorldModel, zero_dvl

LOSS_WEIGHTS = {"latent": 1.0, "velocity": 1.0, "sonar": 0.5, "cross_modal": 0.1, "action": 2.0}
ACTION_MARGIN = 0.02
# A window's commands are "non-negligible" when the mean absolute command over its K x 8
# entries is at least this (5 % of full scale); below it, u, -u and 0 are physically almost the
# same sequence and the margin would ask for a distinction the data cannot support.
ACTIVE_COMMAND_THRESHOLD = 0.05


def cosine_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """1 - cos(a, b) per row, (N, D) x (N, D) -> (N,), computed in float32."""
    return 1.0 - F.cosine_similarity(a.float(), b.float(), dim=-1, eps=1e-6)


def masked_mean(values: torch.Tensor, weights: torch.Tensor | None) -> torch.Tensor:
    """Mean of ``values`` (N,) weighted by ``weights`` (N,) in {0, 1}; 0 (with grad) if no weight."""
    if weights is None:
        return values.mean()
    weights = weights.to(values.dtype)
    return (values * weights).sum() / weights.sum().clamp_min(1.0)


def latent_loss(z_pred: torch.Tensor, z_target: torch.Tensor) -> torch.Tensor:
    """L_lat: mean cosine distance between predicted (N, 64) and target (N, 64) future latents."""
    return cosine_distance(z_pred, z_target).mean()


def velocity_loss(dv_pred: torch.Tensor, dv_target: torch.Tensor, valid: torch.Tensor | None = None) -> torch.Tensor:
    """L_vel: L1 between (N, 3) velocity changes (m/s), mean over components and valid rows."""
    return masked_mean((dv_pred.float() - dv_target.float()).abs().mean(dim=-1), valid)


def sonar_profile_loss(profile_pred: torch.Tensor, profile_target: torch.Tensor) -> torch.Tensor:
    """L_sonar: L1 between (N, 32) future sonar profiles (intensity in [0, 1])."""
    return (profile_pred.float() - profile_target.float()).abs().mean()


def cross_modal_loss(h_camera: torch.Tensor, h_sonar: torch.Tensor, both_valid: torch.Tensor) -> torch.Tensor:
    """L_cm: cosine distance between current camera and sonar embeddings (N, 64), over rows where
    both streams are present (``both_valid`` (N,) in {0, 1})."""
    return masked_mean(cosine_distance(h_camera, h_sonar), both_valid)


def active_commands(actions: torch.Tensor, threshold: float = ACTIVE_COMMAND_THRESHOLD) -> torch.Tensor:
    """(N,) float in {0, 1}: 1 where mean |u| over the window's (K, 8) commands >= ``threshold``."""
    return (actions.abs().mean(dim=(-2, -1)) >= threshold).float()


def action_margin_loss(error_executed: torch.Tensor, error_inverse: torch.Tensor, error_zero: torch.Tensor,
                       active: torch.Tensor, margin: float = ACTION_MARGIN) -> torch.Tensor:
    """L_act = 1/2 sum_{u~ in {-u, 0}} max(0, margin + e(u) - e(u~)), mean over active rows.

    The errors are latent prediction errors e(.) = 1 - cos(P(z, ., dt), z+) per row (N,);
    ``active`` (N,) in {0, 1} selects the windows with non-negligible commands.
    """
    hinge = 0.5 * (F.relu(margin + error_executed - error_inverse) + F.relu(margin + error_executed - error_zero))
    return masked_mean(hinge, active)


def total_loss(terms: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """Weighted sum of whichever terms are present (keys of ``LOSS_WEIGHTS``)."""
    return sum(LOSS_WEIGHTS[name] * value for name, value in terms.items())  # type: ignore[return-value]


def sample_sensor_dropout(batch_size: int, exteroceptive_p: float, dvl_p: float,
                          generator: torch.Generator | None = None,
                          device: torch.device | str = "cpu") -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Draw the robust training corruption for ``batch_size`` windows.

    With probability ``exteroceptive_p`` a window loses one exteroceptive stream, camera or sonar
    with equal chance (never both: the window keeps one view); independently, with probability
    ``dvl_p`` its DVL velocity and altitude are dropped. Returns float (B,) keep-flags
    (camera, sonar, dvl), 1 = keep.
    """
    draws = torch.rand(batch_size, 3, generator=generator, device=device)
    drop_extero = draws[:, 0] < exteroceptive_p
    drop_camera = drop_extero & (draws[:, 1] < 0.5)
    drop_sonar = drop_extero & ~(draws[:, 1] < 0.5)
    drop_dvl = draws[:, 2] < dvl_p
    return (~drop_camera).float(), (~drop_sonar).float(), (~drop_dvl).float()


def corrupt_observation(batch: Mapping[str, torch.Tensor], config: MethodConfig,
                        generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    """The current observation after the method's training-time dropout (a no-op without dropout).

    Returns a new dict with ``camera``, ``sonar``, ``proprio`` (DVL zeroed where dropped) and
    ``mask`` (camera/sonar flags cleared where dropped); inputs are zeroed later by the model.
    """
    observation = {k: batch[k] for k in ("camera", "sonar", "proprio", "mask")}
    if config.exteroceptive_dropout == 0 and config.dvl_dropout == 0:
        return observation
    keep_camera, keep_sonar, keep_dvl = sample_sensor_dropout(
        batch["mask"].shape[0], config.exteroceptive_dropout, config.dvl_dropout, generator,
        batch["mask"].device)
    mask = batch["mask"].clone()
    mask[:, 0] *= keep_camera
    mask[:, 1] *= keep_sonar
    observation["mask"] = mask
    observation["proprio"] = zero_dvl(batch["proprio"], keep_dvl)
    return observation


def future_observation(batch: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The o_{t+K} observation dict of a window batch (uncorrupted: targets see what was recorded)."""
    return {k: batch[f"future_{k}"] for k in ("camera", "sonar", "proprio", "mask")}


def velocity_valid(batch: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """(B,) 1 where the DVL was locked at t and t+K, i.e. ``target_dv`` is a real measurement."""
    return batch["dvl_valid"].float() * batch["future_dvl_valid"].float()


def latent_errors_for_alternatives(model: WorldModel, z: torch.Tensor, actions: torch.Tensor, dt: torch.Tensor,
                                   z_target: torch.Tensor, alternatives: tuple[str, ...]
                                   ) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """Predicted latents for the executed actions and latent errors e(.) for it and alternatives.

    One transition pass over the stacked sequences [u; -u; 0] (those named in ``alternatives``
    from "inverse", "zero") shares the single encoder pass. Returns (z_pred_executed (B, 64),
    [e(u), e(alt_1), ...] each (B,)).
    """
    sequences = [actions]
    for name in alternatives:
        sequences.append(-actions if name == "inverse" else torch.zeros_like(actions))
    count = len(sequences)
    z_pred = model.transition(z.repeat(count, 1), torch.cat(sequences), dt.repeat(count, 1))
    errors = cosine_distance(z_pred, z_target.repeat(count, 1)).chunk(count)
    return z_pred[: z.shape[0]], list(errors)


def training_losses(model: WorldModel, batch: Mapping[str, torch.Tensor],
                    generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
    """All loss terms of ``model.config`` on one window batch, plus ``"total"``.

    Runs under the caller's autocast; every term is computed in float32.
    """
    config = model.config
    observation = corrupt_observation(batch, config, generator)
    encoded = model.encode(observation)
    actions, dt = batch["actions"], batch["dt"]
    terms: dict[str, torch.Tensor] = {}
    if config.uses_latent_target:
        z_target = model.target_latent(future_observation(batch))
        alternatives = ("inverse", "zero") if config.action_margin_loss else ()
        z_pred, errors = latent_errors_for_alternatives(model, encoded.z, actions, dt, z_target, alternatives)
        if config.latent_loss:
            terms["latent"] = latent_loss(z_pred, z_target)
        if config.action_margin_loss:
            terms["action"] = action_margin_loss(errors[0], errors[1], errors[2], active_commands(actions))
    else:
        z_pred = model.transition(encoded.z, actions, dt)
    outputs = model.heads(z_pred)
    terms["velocity"] = velocity_loss(outputs["dv"], batch["target_dv"], velocity_valid(batch))
    terms["sonar"] = sonar_profile_loss(outputs["sonar_profile"], batch["target_sonar_profile"])
    if config.uses_cross_modal:
        both = observation["mask"][:, 0] * observation["mask"][:, 1]
        terms["cross_modal"] = cross_modal_loss(encoded.h_camera, encoded.h_sonar, both)
    terms["total"] = total_loss(terms)
    return terms
