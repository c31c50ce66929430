"""The shared candidate action library of the receding-horizon planner (SPEC section 6).

Every learned method scores exactly the same fixed-shape library, rebuilt at each 2 Hz replan
from three per-environment quantities: the goal direction in the body frame (goal-aligned
mixtures), the previous command (previous-action hold) and the planner's body-velocity estimate
(braking pulse). Primitives are defined as body wrench directions and mapped through the
vehicle's thruster allocation, so every method uses the same physical actuation.

Layout of the ``C = 59`` candidates (index ranges, see :func:`candidate_names`):

* ``0`` neutral hold, ``1`` previous-action hold, ``2`` braking pulse;
* ``3 .. 34`` axis primitives: surge, sway, heave, yaw x sign (+, -) x 4 amplitudes, held;
* ``35 .. 58`` goal-aligned mixtures: (translate, translate+turn) x (hold, pulse, ramp) x 4 amplitudes.

Amplitudes are the peak thruster command of a primitive: ``0.30 x g x {0.60, 0.85, 1.00, 1.15}`` =
``{0.235, 0.333, 0.391, 0.450}`` with ``g = 0.45 / 0.345`` (the paper has ``g = 1``; see
:data:`AMPLITUDE_GAIN`); every candidate is finally clipped element-wise to ``|u| <= 0.45``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from aquajepa.facts import ACTION_DIM, HORIZON

NOMINAL_AMPLITUDE = 0.30  # the paper's nominal amplitude (also the braking pulse's)
AMPLITUDE_SCALES = (0.60, 0.85, 1.00, 1.15)
COMMAND_LIMIT = 0.45
# Deviation (docs/planner.md "Amplitudes"): the paper's amplitudes 0.30 x scales top out at 0.345,
# which on the paper's (Stonefish) thruster is about 2.0 N per thruster and ~0.17 m/s of surge:
# slower than the shifted current (0.18 m/s) and too slow for the routes in 55 s. The library is
# stretched so that its largest amplitude is the paper's command limit (3.4 N, ~0.22 m/s).
AMPLITUDE_GAIN = COMMAND_LIMIT / (NOMINAL_AMPLITUDE * max(AMPLITUDE_SCALES))
AMPLITUDES = tuple(min(COMMAND_LIMIT, NOMINAL_AMPLITUDE * AMPLITUDE_GAIN * s) for s in AMPLITUDE_SCALES)

# Body wrench axes in the order of ``allocation_matrix`` rows.
WRENCH_AXES = ("surge", "sway", "heave", "roll", "pitch", "yaw")
PRIMITIVE_AXES = ("surge", "sway", "heave", "yaw")
MIXTURES = ("translate", "translate_turn")
PROFILE_NAMES = ("hold", "pulse", "ramp")
PULSE_STEPS = 2  # 0.2 s of thrust, then neutral
BRAKE_MIN_SPEED = 1e-3  # m/s; below this the braking pulse is neutral (no direction to brake)
TURN_SATURATION = np.pi / 2  # rad; bearing at which the turn component reaches full amplitude


def temporal_profiles(horizon: int = HORIZON) -> dict[str, np.ndarray]:
    """Unit temporal profiles over the horizon, each (K,) in [0, 1].

    hold: constant 1; pulse: 1 for the first ``PULSE_STEPS`` steps, then 0; ramp: (k+1)/K.
    """
    pulse = np.zeros(horizon)
    pulse[: min(PULSE_STEPS, horizon)] = 1.0
    return {"hold": np.ones(horizon), "pulse": pulse, "ramp": np.arange(1, horizon + 1) / horizon}


def candidate_names(horizon: int = HORIZON) -> list[str]:
    """Names of the library's candidates in index order (length ``C``)."""
    del horizon  # the library size does not depend on K
    names = ["neutral_hold", "previous_hold", "brake_pulse"]
    for axis in PRIMITIVE_AXES:
        for sign in ("+", "-"):
            names += [f"{axis}{sign}_a{a:.3f}" for a in AMPLITUDES]
    for mixture in MIXTURES:
        for profile in PROFILE_NAMES:
            names += [f"goal_{mixture}_{profile}_a{a:.3f}" for a in AMPLITUDES]
    return names


NUM_CANDIDATES = len(candidate_names())


def _peak_normalize(patterns: np.ndarray) -> np.ndarray:
    peak = np.abs(patterns).max(axis=-1, keepdims=True)
    if np.any(peak <= 0):
        raise ValueError("thruster allocation maps a wrench axis to an all-zero command")
    return np.asarray(patterns / peak)


@dataclass(frozen=True)
class PrimitiveBasis:
    """Thruster-command patterns of the six body-wrench axes, each scaled to peak |u| = 1.

    ``patterns`` is (6, 8) float32 (rows surge, sway, heave, roll, pitch, yaw). Built once from
    the vehicle's allocation; the allocation is linear (a pseudo-inverse), so mixtures are
    linear combinations of these rows.
    """

    patterns: torch.Tensor

    @classmethod
    def from_allocation(cls, wrench_to_command: Callable[[np.ndarray], np.ndarray] | None = None
                        ) -> PrimitiveBasis:
        """Map the six unit wrenches through ``wrench_to_command`` ((..., 6) -> (..., 8)).

        Defaults to :func:`aquajepa.sim.vehicle.wrench_to_command` (BlueROV2 Heavy).
        """
        if wrench_to_command is None:
            from aquajepa.sim.vehicle import wrench_to_command as bluerov2_allocation

            wrench_to_command = bluerov2_allocation
        raw = np.asarray(wrench_to_command(np.eye(6)), dtype=np.float64)
        if raw.shape != (6, ACTION_DIM):
            raise ValueError(f"wrench_to_command must map (6, 6) to (6, 8), got {raw.shape}")
        return cls(torch.as_tensor(_peak_normalize(raw), dtype=torch.float32))

    def axis(self, name: str) -> torch.Tensor:
        """Peak-normalized (8,) command pattern of one wrench axis."""
        return self.patterns[WRENCH_AXES.index(name)]


def _unit(vectors: torch.Tensor, eps: float = 1e-9) -> tuple[torch.Tensor, torch.Tensor]:
    norm = torch.linalg.vector_norm(vectors, dim=-1, keepdim=True)
    return vectors / norm.clamp_min(eps), norm


def _translation_command(basis: PrimitiveBasis, direction_body: torch.Tensor) -> torch.Tensor:
    """(B, 3) body direction -> (B, 8) command pattern with peak |u| = 1 (zero for zero input)."""
    unit, norm = _unit(direction_body)
    pattern = unit @ basis.patterns[:3]
    peak = pattern.abs().amax(dim=-1, keepdim=True)
    return torch.where(norm > 1e-9, pattern / peak.clamp_min(1e-9), torch.zeros_like(pattern))


def build_candidates(basis: PrimitiveBasis, goal_body: torch.Tensor, previous_command: torch.Tensor,
                     velocity_body: torch.Tensor, horizon: int = HORIZON) -> torch.Tensor:
    """Build the candidate library for a batch of environments.

    Args:
        basis: thruster patterns from :meth:`PrimitiveBasis.from_allocation`.
        goal_body: (B, 3) goal displacement in the body frame (m); only its direction is used.
        previous_command: (B, 8) last executed command in [-1, 1].
        velocity_body: (B, 3) the planner's body-velocity estimate (m/s), for the braking pulse.
        horizon: K, steps per candidate.

    Returns:
        (B, C, K, 8) float32 commands with |u| <= 0.45, C = :data:`NUM_CANDIDATES`.
    """
    goal_body = goal_body.to(torch.float32)
    batch = goal_body.shape[0]
    profiles = {k: torch.as_tensor(v, dtype=torch.float32) for k, v in temporal_profiles(horizon).items()}
    amps = torch.tensor(AMPLITUDES, dtype=torch.float32)
    hold, pulse = profiles["hold"], profiles["pulse"]

    def sequence(pattern: torch.Tensor, profile: torch.Tensor) -> torch.Tensor:
        # (B, 8) x (K,) -> (B, 1, K, 8)
        return (profile[None, :, None] * pattern[:, None, :])[:, None]

    neutral = torch.zeros(batch, 1, horizon, ACTION_DIM)
    previous = sequence(previous_command.to(torch.float32), hold)
    brake_dir = -velocity_body.to(torch.float32)
    brake_dir = torch.where(torch.linalg.vector_norm(brake_dir, dim=-1, keepdim=True) > BRAKE_MIN_SPEED,
                            brake_dir, torch.zeros_like(brake_dir))
    brake = sequence(NOMINAL_AMPLITUDE * _translation_command(basis, brake_dir), pulse)

    # Axis primitives: (4 axes x 2 signs x 4 amps, 8), identical for every environment.
    signed = torch.stack([s * basis.axis(a) for a in PRIMITIVE_AXES for s in (1.0, -1.0)])
    axis_cmds = (signed[:, None, :] * amps[None, :, None]).reshape(-1, ACTION_DIM)
    axis_seq = (hold[None, :, None] * axis_cmds[:, None, :]).expand(batch, -1, -1, -1)

    # Goal-aligned mixtures: translation toward the goal, optionally plus a turn to face it.
    translate = _translation_command(basis, goal_body)
    bearing = torch.atan2(goal_body[:, 1], goal_body[:, 0])
    turn_fraction = (bearing / TURN_SATURATION).clamp(-1.0, 1.0)
    # A goal straight above/below has no bearing: no turn.
    horizontal = torch.linalg.vector_norm(goal_body[:, :2], dim=-1) > 1e-6
    turn_fraction = torch.where(horizontal, turn_fraction, torch.zeros_like(turn_fraction))
    translate_turn = translate + turn_fraction[:, None] * basis.axis("yaw")[None, :]
    mixtures = []
    for pattern in (translate, translate_turn):
        for name in PROFILE_NAMES:
            # (B, 4 amps, K, 8)
            mixtures.append(amps[None, :, None, None] * profiles[name][None, None, :, None]
                            * pattern[:, None, None, :])
    library = torch.cat([neutral, previous, brake, axis_seq, *mixtures], dim=1)
    return library.clamp(-COMMAND_LIMIT, COMMAND_LIMIT)
