"""The reactive baseline: a goal-seeking control law with no learned model (SPEC section 3).

At every 2 Hz update (the command is held in between, like the planner's)::

    v*      = desired_velocity(goal_body)                  (the planner's capped target, m/s)
    c_xyz   = K_ff v* + K_fb valid (v* - v_dvl)             (translation coefficients, command units)
    c_yaw   = A_yaw clip(bearing / (pi/2), -1, 1)           (turn to face the goal, if >= 1 m away)
    sonar   : n_L, n_C, n_R = fraction of beams in the port, centre and starboard thirds of the
              fan whose strongest return in the nearest third of range (0.5-3.7 m) is >= 0.3
    c_x     <- c_x - K_brake max(0, n_C - T)                 (slow down in front of a return)
    c_y     <- c_y + K_side (n_R - n_L)                      (sidestep to the freer side)
    u       = clip(sum_axis c_axis P_axis, -0.45, 0.45)

with ``P_axis`` the thruster patterns of the shared allocation (peak 1). Feedback on DVL velocity
is used only while the DVL is valid; during DVL loss the law is feed-forward. The sonar is the
raw polar image (beams port to starboard, bins near to far); no privileged odometry is used
except the goal displacement, exactly as for the planner.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from aquajepa.control.candidates import COMMAND_LIMIT, NOMINAL_AMPLITUDE, PrimitiveBasis
from aquajepa.control.planner import VELOCITY_CAP, desired_velocity


@dataclass(frozen=True)
class ReactiveGains:
    """Gains of the reactive law (command units per m/s, per unit sonar intensity)."""

    feedforward: float = NOMINAL_AMPLITUDE / VELOCITY_CAP  # the capped speed maps to amplitude 0.30
    feedback: float = 1.0
    yaw_amplitude: float = 0.5 * NOMINAL_AMPLITUDE
    yaw_min_distance: float = 1.0  # m horizontal; closer than this the heading is left alone
    occupancy_threshold: float = 0.10  # fraction of centre beams with a near return before braking
    brake: float = 1.0
    sidestep: float = 0.6


RETURN_INTENSITY = 0.3  # raw sonar intensity that counts as an echo (noise floor ~0.05, pillars 0.7-1)


def sonar_sectors(sonar: np.ndarray | torch.Tensor, intensity: float = RETURN_INTENSITY) -> torch.Tensor:
    """Near-range occupancy per sector: (B, beams, bins) raw sonar -> (B, 3) in [0, 1].

    Sectors are the port, centre and starboard thirds of the beams (beam 0 = port); a beam is
    occupied when its strongest return within the nearest third of the range bins is >= ``intensity``.
    """
    sonar = torch.as_tensor(sonar, dtype=torch.float32)
    if sonar.ndim != 3:
        raise ValueError(f"sonar must be (B, beams, bins), got {tuple(sonar.shape)}")
    occupied = (sonar[:, :, : -(-sonar.shape[2] // 3)].amax(dim=2) >= intensity).float()
    return torch.stack([part.mean(dim=1) for part in torch.tensor_split(occupied, 3, dim=1)], dim=1)


def reactive_command(basis: PrimitiveBasis, goal_body: torch.Tensor, dvl_velocity: torch.Tensor,
                     dvl_valid: torch.Tensor, sonar: np.ndarray | torch.Tensor,
                     gains: ReactiveGains = ReactiveGains()) -> torch.Tensor:
    """The reactive law for B environments.

    Args:
        basis: the shared thruster patterns.
        goal_body: (B, 3) goal displacement in the body frame (m).
        dvl_velocity: (B, 3) DVL body velocity (m/s); used only where ``dvl_valid``.
        dvl_valid: (B,) bool.
        sonar: (B, beams, bins) raw sonar intensity in [0, 1].
        gains: the law's gains.

    Returns:
        (B, 8) thruster commands with |u| <= 0.45.
    """
    goal_body = goal_body.to(torch.float32)
    target = desired_velocity(goal_body)
    valid = dvl_valid.to(torch.float32)[:, None]
    coeff = gains.feedforward * target + gains.feedback * valid * (target - dvl_velocity.to(torch.float32))
    port, centre, starboard = sonar_sectors(sonar).unbind(dim=1)
    surge = coeff[:, 0] - gains.brake * (centre - gains.occupancy_threshold).clamp_min(0.0)
    sway = coeff[:, 1] + gains.sidestep * (starboard - port)
    bearing = torch.atan2(goal_body[:, 1], goal_body[:, 0])
    far = torch.linalg.vector_norm(goal_body[:, :2], dim=-1) >= gains.yaw_min_distance
    yaw = torch.where(far, gains.yaw_amplitude * (bearing / (np.pi / 2)).clamp(-1.0, 1.0),
                      torch.zeros_like(bearing))
    command = (surge[:, None] * basis.axis("surge") + sway[:, None] * basis.axis("sway")
               + coeff[:, 2:3] * basis.axis("heave") + yaw[:, None] * basis.axis("yaw"))
    return command.clamp(-COMMAND_LIMIT, COMMAND_LIMIT)
