"""The action-conditioned world model shared by every method: encoder, transition, heads, target.

Feed-forward methods summarize the K commands with a GRU (q_t) and predict
``z_hat = P([z; q; dt])``; the recurrent baseline applies a GRUCell once per command with input
``[u_k; dt / K]``. Heads decode the predicted latent into the velocity change (3, m/s, body) and
the 32-bin future sonar profile. JEPA methods with an EMA target keep a momentum copy of the
observation encoder (SPEC section 2).
"""

from __future__ import annotations

import copy
from collections.abc import Mapping

import torch
from torch import nn

from aquajepa.facts import ACTION_DIM, DVL_PROPRIO_INDICES, HORIZON, PROPRIO_DIM, SONAR_PROFILE_BINS
from aquajepa.models.encoders import LATENT_DIM, MLP_HIDDEN, EncoderOutput, ObservationEncoder, mlp
from aquajepa.models.image_size import check_image_size
from aquajepa.models.registry import MethodConfig

VELOCITY_DIM = 3
EMA_MOMENTUM = 0.99
# Floor on the per-feature std used for normalization: a near-constant feature (e.g. a quaternion
# component in level flight) must not be blown up into noise.
PROPRIO_STD_FLOOR = 1e-3

OBSERVATION_KEYS = ("camera", "sonar", "proprio", "mask")


def zero_dvl(proprio: torch.Tensor, keep: torch.Tensor | None = None) -> torch.Tensor:
    """Zero DVL velocity and altitude (physical units, like the simulator during lost lock).

    proprio (B, 15); keep (B,) in {0, 1} (1 = keep the DVL reading) or None = zero every row.
    Returns a new tensor.
    """
    dvl = torch.zeros(proprio.shape[-1], dtype=torch.bool, device=proprio.device)
    dvl[list(DVL_PROPRIO_INDICES)] = True
    if keep is None:
        return proprio.masked_fill(dvl, 0.0)
    factor = torch.where(dvl, keep.to(proprio.dtype)[:, None], torch.ones_like(proprio))
    return proprio * factor


def _zero_where_masked(images: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """images (B, C, H, W) with the rows where keep (B,) == 0 set to zero.

    The all-valid shortcut reads a tensor value, which a traced ONNX graph cannot; the export
    keeps the multiplication (by 1.0 where valid: the same numbers).
    """
    if not torch.onnx.is_in_onnx_export() and bool(keep.min() >= 1.0):
        return images
    return images * keep[:, None, None, None].to(images.dtype)


def gru_final_state(gru: nn.GRU, actions: torch.Tensor) -> torch.Tensor:
    """Final hidden state (N, H) of a one-layer, batch-first ``nn.GRU`` over actions (N, K, I), h0 = 0.

    The same function of the same weights as ``gru(actions)[1][-1]``, unrolled with
    ``torch.gru_cell`` (the kernel behind ``nn.GRUCell``): on CPU this is faster for short
    sequences than ``nn.GRU``'s fused path. Inference helper for the planner.
    """
    if gru.num_layers != 1 or gru.bidirectional or not gru.batch_first or not gru.bias:
        raise ValueError("gru_final_state needs a one-layer, unidirectional, batch-first GRU with biases")
    weights = (gru.weight_ih_l0, gru.weight_hh_l0, gru.bias_ih_l0, gru.bias_hh_l0)
    h = actions.new_zeros(actions.shape[0], gru.hidden_size)
    for k in range(actions.shape[1]):
        h = torch.gru_cell(actions[:, k], h, *weights)
    return h


def shared_candidate_columns(candidates: torch.Tensor) -> torch.Tensor:
    """(C,) bool: candidate columns whose sequence is identical in every row of candidates (B, C, K, A).

    Fixed primitives (neutral, axis-aligned) are the same for every environment; anything that
    depends on the goal, the previous command or the velocity generally is not.
    """
    same = candidates == candidates[:1]
    return same.flatten(2).all(dim=2).all(dim=0)


def candidate_action_summary(gru: nn.GRU, candidates: torch.Tensor) -> torch.Tensor:
    """Action summaries q (B, C, H) of candidates (B, C, K, A): :func:`gru_final_state` per sequence,
    computed once for a column shared by all B rows and broadcast (for 120 environments and the
    59-candidate library, 3,153 GRU rows instead of 7,080).

    Inside an ONNX export (whose graph cannot depend on which columns coincide) every row is
    summarized: the same function of the same weights.
    """
    batch, count, steps, width = candidates.shape
    if torch.onnx.is_in_onnx_export():
        return gru_final_state(gru, candidates.reshape(-1, steps, width)).reshape(batch, count, -1)
    shared = shared_candidate_columns(candidates)
    shared_cols = shared.nonzero().squeeze(1)
    own_cols = (~shared).nonzero().squeeze(1)
    rows = torch.cat([candidates[0, shared_cols], candidates[:, own_cols].reshape(-1, steps, width)])
    summary = gru_final_state(gru, rows)
    q = summary.new_empty(batch, count, summary.shape[-1])
    q[:, shared_cols] = summary[:len(shared_cols)]
    q[:, own_cols] = summary[len(shared_cols):].reshape(batch, len(own_cols), summary.shape[-1])
    return q


class WorldModel(nn.Module):
    """One trained method. ``predict``/``predict_candidates`` are the planner's interface.

    Args:
        config: the method (registry entry).
        image_size: (H, W) of camera and sonar inputs.
        proprio_mean, proprio_std: (15,) normalization of the physical proprio vector.
        horizon: K, commands per training window (the trainer sets it from its data); recorded in
            the checkpoint so a planner can refuse a model trained for another horizon.
        seed: training seed (-1 if unknown); kept for bookkeeping.
    """

    def __init__(self, config: MethodConfig, image_size: tuple[int, int], proprio_mean: torch.Tensor,
                 proprio_std: torch.Tensor, horizon: int = HORIZON, seed: int = -1) -> None:
        super().__init__()
        self.config = config
        self.method = config.name
        self.seed = int(seed)
        self.image_size = check_image_size(image_size)
        self.horizon = int(horizon)
        mean = torch.as_tensor(proprio_mean, dtype=torch.float32).reshape(-1)
        std = torch.as_tensor(proprio_std, dtype=torch.float32).reshape(-1)
        if mean.numel() != PROPRIO_DIM or std.numel() != PROPRIO_DIM:
            raise ValueError(f"proprio_mean/proprio_std must have {PROPRIO_DIM} entries, got {mean.numel()}/{std.numel()}")
        if not (torch.isfinite(mean).all() and torch.isfinite(std).all()):
            raise ValueError("proprio_mean/proprio_std contain non-finite values")
        self.register_buffer("proprio_mean", mean)
        self.register_buffer("proprio_inv_std", 1.0 / std.clamp_min(PROPRIO_STD_FLOOR))
        # Permanent sensor configuration (1 = stream available to this method).
        self.register_buffer("sensor_mask", torch.tensor(
            [float(config.use_camera), float(config.use_sonar), 1.0]))

        self.encoder = ObservationEncoder(config.use_camera, config.use_sonar, config.explicit_masks)
        if config.transition == "feedforward":
            self.action_encoder: nn.GRU | None = nn.GRU(ACTION_DIM, LATENT_DIM, batch_first=True)
            self.predictor: nn.Module = mlp(2 * LATENT_DIM + 1, MLP_HIDDEN, LATENT_DIM)
        else:
            self.action_encoder = None
            self.predictor = nn.GRUCell(ACTION_DIM + 1, LATENT_DIM)
        self.velocity_head = mlp(LATENT_DIM, LATENT_DIM, VELOCITY_DIM)
        self.sonar_head = mlp(LATENT_DIM, LATENT_DIM, SONAR_PROFILE_BINS)
        if config.uses_latent_target and config.target == "ema":
            self.target_encoder: ObservationEncoder | None = copy.deepcopy(self.encoder)
            self.target_encoder.requires_grad_(False)
        else:
            self.target_encoder = None

    # ----------------------------------------------------------------------------------- inputs
    def prepare_observation(self, inputs: Mapping[str, torch.Tensor],
                            mask: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
        """Apply the method's permanent masks, zero masked inputs, normalize proprio.

        inputs: ``camera`` (B, 3, H, W), ``sonar`` (B, 1, H, W), ``proprio`` (B, 15) physical,
        ``mask`` (B, 3). ``mask`` overrides ``inputs["mask"]`` (training-time dropout).
        Returns (camera, sonar, proprio_normalized, mask), all float32.
        """
        missing = [k for k in OBSERVATION_KEYS if k not in inputs]
        if missing:
            raise ValueError(f"observation inputs lack key(s) {missing}")
        camera, sonar = inputs["camera"], inputs["sonar"]
        if tuple(camera.shape[-2:]) != self.image_size or tuple(sonar.shape[-2:]) != self.image_size:
            raise ValueError(f"{self.method}: image size {tuple(camera.shape[-2:])} (camera) / "
                             f"{tuple(sonar.shape[-2:])} (sonar) differs from the model's {self.image_size}")
        m = (inputs["mask"] if mask is None else mask).float() * self.sensor_mask
        # Zero the raw inputs of masked streams (the w/o-masks ablation relies on this); a
        # permanently disabled stream is never encoded, so it needs no zeroing, and a stream
        # valid in every row is passed through without a full pass over its pixels.
        if self.config.use_camera:
            camera = _zero_where_masked(camera, m[:, 0])
        if self.config.use_sonar:
            sonar = _zero_where_masked(sonar, m[:, 1])
        proprio = (inputs["proprio"].float() * m[:, 2:3] - self.proprio_mean) * self.proprio_inv_std
        return camera, sonar, proprio, m

    def encode(self, inputs: Mapping[str, torch.Tensor], mask: torch.Tensor | None = None) -> EncoderOutput:
        """Online encoder: z (B, 64) and per-modality embeddings."""
        return self.encoder(*self.prepare_observation(inputs, mask))

    @torch.no_grad()
    def target_latent(self, inputs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """z+ = sg(E_bar(o)) (B, 64): the EMA encoder, or the online encoder for online targets."""
        encoder = self.target_encoder if self.target_encoder is not None else self.encoder
        return encoder(*self.prepare_observation(inputs)).z

    # ------------------------------------------------------------------------------- dynamics
    def transition(self, z: torch.Tensor, actions: torch.Tensor, dt: torch.Tensor) -> torch.Tensor:
        """Predicted future latent (N, 64) from z (N, 64), actions (N, K, 8) in [-1, 1], dt (N, 1) s."""
        if actions.ndim != 3 or actions.shape[-1] != ACTION_DIM:
            raise ValueError(f"actions must be (N, K, {ACTION_DIM}), got {tuple(actions.shape)}")
        dt = dt.reshape(-1, 1).to(z.dtype)
        if self.action_encoder is not None:
            # The GRU is tiny: run it in float32 outside autocast, which would otherwise recast
            # its weights at every time step.
            with torch.autocast(z.device.type, enabled=False):
                _, q = self.action_encoder(actions.float())
            q = q[-1].to(z.dtype)
            return self.predictor(torch.cat([z, q, dt], dim=1))
        # Recurrent baseline: one GRUCell step per command, each carrying its share of dt
        # (float32 outside autocast, like the GRU above).
        with torch.autocast(z.device.type, enabled=False):
            h = z.float()
            step_dt = (dt / actions.shape[1]).float()
            for k in range(actions.shape[1]):
                h = self.predictor(torch.cat([actions[:, k].float(), step_dt], dim=1), h)
        return h

    def heads(self, z_future: torch.Tensor) -> dict[str, torch.Tensor]:
        """{"dv": (N, 3) m/s, "sonar_profile": (N, 32)} from a predicted latent (N, 64)."""
        return {"dv": self.velocity_head(z_future), "sonar_profile": self.sonar_head(z_future)}

    @torch.no_grad()
    def update_target(self, momentum: float = EMA_MOMENTUM) -> None:
        """EMA step theta_bar <- m theta_bar + (1 - m) theta, one fused foreach op over all tensors."""
        if self.target_encoder is None:
            return
        target = list(self.target_encoder.parameters())
        online = list(self.encoder.parameters())
        torch._foreach_lerp_(target, online, 1.0 - momentum)

    # ----------------------------------------------------------------------- planner interface
    @staticmethod
    def _autocast(device: torch.device, amp: bool):
        device_type = device.type
        return torch.autocast(device_type, dtype=torch.bfloat16, enabled=amp and device_type in ("cpu", "cuda"))

    @torch.inference_mode()
    def predict(self, inputs: Mapping[str, torch.Tensor], actions: torch.Tensor, dt: torch.Tensor,
                amp: bool = True) -> dict[str, torch.Tensor]:
        """{"dv": (B, 3), "sonar_profile": (B, 32)} float32 for actions (B, K, 8) and dt (B, 1) s."""
        out = self.predict_candidates(inputs, actions[:, None], dt, amp=amp)
        return {k: v[:, 0] for k, v in out.items()}

    @torch.inference_mode()
    def predict_candidates(self, inputs: Mapping[str, torch.Tensor], candidates: torch.Tensor,
                           dt: torch.Tensor, amp: bool = True) -> dict[str, torch.Tensor]:
        """Score C candidate sequences per observation, encoding each observation once.

        candidates (B, C, K, 8) in [-1, 1]; dt (B, 1) s. Returns {"dv": (B, C, 3),
        "sonar_profile": (B, C, 32)} float32. The observation encoder runs under bf16 autocast
        when ``amp`` (CPU or CUDA); the per-candidate part runs in float32.
        """
        if candidates.ndim != 4 or candidates.shape[-1] != ACTION_DIM:
            raise ValueError(f"candidates must be (B, C, K, {ACTION_DIM}), got {tuple(candidates.shape)}")
        with self._autocast(candidates.device, amp):
            z = self.encode(inputs).z
        return self.score_candidates(z, candidates, dt)

    def score_candidates(self, z: torch.Tensor, candidates: torch.Tensor, dt: torch.Tensor) -> dict[str, torch.Tensor]:
        """The per-candidate half of :meth:`predict_candidates`: transition and heads from latents.

        z (B, 64) encoded observations (any float dtype), candidates (B, C, K, 8), dt (B, 1) s.
        Returns {"dv": (B, C, 3), "sonar_profile": (B, C, 32)} float32 (the ONNX export traces this).
        """
        batch, count, steps, _ = candidates.shape
        # The B*C-row transition and heads are small matmuls where bf16's casts and bf16
        # LayerNorm/GELU cost more than they save (measured ~7x slower on CPU): float32.
        z_all = z.float()[:, None].expand(batch, count, z.shape[-1]).reshape(batch * count, -1)
        dt_all = dt.float().reshape(batch, 1, 1).expand(batch, count, 1).reshape(batch * count, 1)
        with torch.autocast(candidates.device.type, enabled=False):
            if self.action_encoder is not None:
                # The same function as ``transition``, with the action summary q computed once
                # per distinct candidate column (q depends on the sequence only).
                q = candidate_action_summary(self.action_encoder, candidates.float())
                z_future = self.predictor(torch.cat([z_all, q.reshape(batch * count, -1), dt_all], dim=1))
            else:
                flat = candidates.float().reshape(batch * count, steps, ACTION_DIM)
                z_future = self.transition(z_all, flat, dt_all)
        out = self.heads(z_future)
        return {k: v.reshape(batch, count, -1) for k, v in out.items()}
