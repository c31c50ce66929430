"""Online residual velocity correction shared by every learned method (SPEC section 6).

The residual is an exponential estimate of the model's systematic velocity bias:
``r <- clip((1 - alpha) r + alpha (v_observed - v_predicted), -0.20, 0.20)`` per axis, where
``v_predicted`` is what the planner predicted at the previous replan for the current time
(current base velocity plus the predicted change of the executed candidate, before the residual).
It adapts only while the DVL is valid and the previous prediction also started from a valid DVL
reading; during a DVL-loss window (and for the first replan after it) it is frozen.
"""

from __future__ import annotations

import torch

RESIDUAL_ALPHA = 0.25
RESIDUAL_CLIP = 0.20  # m/s, per axis


def update_residual(residual: torch.Tensor, observed_velocity: torch.Tensor,
                    predicted_velocity: torch.Tensor, adapt: torch.Tensor,
                    alpha: float = RESIDUAL_ALPHA, clip: float = RESIDUAL_CLIP) -> torch.Tensor:
    """One exponential residual update, paused where ``adapt`` is False.

    Args:
        residual: (B, 3) current residual (m/s, body frame).
        observed_velocity: (B, 3) DVL velocity now (m/s).
        predicted_velocity: (B, 3) model prediction for now made at the previous replan (m/s),
            without the residual.
        adapt: (B,) bool, True where the DVL is valid now and the prediction had a valid base.
        alpha: smoothing weight of the new innovation, in (0, 1].
        clip: per-axis bound of the residual (m/s).

    Returns:
        (B, 3) updated residual; rows with ``adapt`` False are returned unchanged.
    """
    if not 0.0 < alpha <= 1.0:
        raise ValueError(f"alpha must be in (0, 1], got {alpha}")
    blended = (1.0 - alpha) * residual + alpha * (observed_velocity - predicted_velocity)
    blended = blended.clamp(-clip, clip)
    return torch.where(adapt[:, None], blended, residual)
