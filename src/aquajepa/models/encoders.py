"""Observation encoders of SPEC section 2: conv image encoders, proprio MLP, mask-aware fusion."""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import nn

from aquajepa.facts import MASK_FIELDS, PROPRIO_DIM
from aquajepa.models import fused

LATENT_DIM = 64
IMAGE_CHANNELS = (32, 64, 96, 128)
GROUPNORM_GROUPS = 8
MASK_DIM = len(MASK_FIELDS)
MLP_HIDDEN = 128


def mlp(in_dim: int, hidden_dim: int, out_dim: int) -> nn.Sequential:
    """Two-layer MLP: Linear -> LayerNorm -> GELU -> Linear (the SPEC's "two-layer MLP, GELU, LayerNorm")."""
    return nn.Sequential(nn.Linear(in_dim, hidden_dim), nn.LayerNorm(hidden_dim), nn.GELU(),
                         nn.Linear(hidden_dim, out_dim))


def channels_last(images: torch.Tensor) -> torch.Tensor:
    """images (B, C, H, W) in channels-last memory order. For C = 1 both orders hold the same bytes;
    the strides are set explicitly so that convolutions still choose (and return) channels-last."""
    if images.shape[1] == 1:
        batch, _, height, width = images.shape
        return images.contiguous().as_strided(images.shape, (height * width, 1, width, 1))
    return images.contiguous(memory_format=torch.channels_last)


class ConvEncoder(nn.Module):
    """Four stride-2 5x5 conv blocks (32/64/96/128, GroupNorm, GELU), global average pool, linear.

    ``forward(x (B, C, H, W) in [0, 1]) -> (B, out_dim)``. On CPU the activations are kept
    channels-last and each GroupNorm+GELU pair runs as one fused kernel (``models.fused``): the
    convolutions then need no layout copies. Same parameters and state-dict keys either way.
    """

    def __init__(self, in_channels: int, out_dim: int = LATENT_DIM) -> None:
        super().__init__()
        blocks: list[nn.Module] = []
        previous = in_channels
        for channels in IMAGE_CHANNELS:
            # No conv bias: the GroupNorm right after re-centres each group, and dropping it saves
            # a full reduction over the conv's output gradient in every backward pass.
            blocks += [nn.Conv2d(previous, channels, kernel_size=5, stride=2, padding=2, bias=False),
                       nn.GroupNorm(GROUPNORM_GROUPS, channels), nn.GELU()]
            previous = channels
        self.blocks = nn.Sequential(*blocks)
        self.proj = nn.Linear(previous, out_dim)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        if fused.use_fused(images):
            features = channels_last(images)
            layers = list(self.blocks)
            for conv, norm in zip(layers[0::3], layers[1::3], strict=True):
                features = fused.group_norm_gelu(conv(features), norm)
        else:
            features = self.blocks(images)
        return self.proj(features.mean(dim=(2, 3)))


class EncoderOutput(NamedTuple):
    """``z`` (B, 64) fused latent; ``h_camera``/``h_sonar`` (B, 64) per-modality embeddings
    before masking (zeros for a permanently disabled stream)."""

    z: torch.Tensor
    h_camera: torch.Tensor
    h_sonar: torch.Tensor


class ObservationEncoder(nn.Module):
    """E(o) = F([m_I h_I; m_S h_S; m_p h_p; m]) (explicit masks) or F([h_I; h_S; h_p]) (hidden).

    A permanently disabled stream has no encoder and contributes zeros. The caller zeroes the raw
    inputs of masked modalities (see ``WorldModel.prepare_observation``) so that the hidden-mask
    ablation still receives zeroed inputs.
    """

    def __init__(self, use_camera: bool = True, use_sonar: bool = True, explicit_masks: bool = True,
                 latent_dim: int = LATENT_DIM) -> None:
        super().__init__()
        self.use_camera = use_camera
        self.use_sonar = use_sonar
        self.explicit_masks = explicit_masks
        self.latent_dim = latent_dim
        self.camera = ConvEncoder(3, latent_dim) if use_camera else None
        self.sonar = ConvEncoder(1, latent_dim) if use_sonar else None
        self.proprio = mlp(PROPRIO_DIM, MLP_HIDDEN, latent_dim)
        fusion_in = 3 * latent_dim + (MASK_DIM if explicit_masks else 0)
        self.fusion = mlp(fusion_in, MLP_HIDDEN, latent_dim)

    def forward(self, camera: torch.Tensor, sonar: torch.Tensor, proprio: torch.Tensor,
                mask: torch.Tensor) -> EncoderOutput:
        """camera (B, 3, H, W), sonar (B, 1, H, W), proprio (B, 15) normalized, mask (B, 3) in {0, 1}."""
        batch = proprio.shape[0]
        h_proprio = self.proprio(proprio)
        zeros = h_proprio.new_zeros(batch, self.latent_dim)
        h_camera = self.camera(camera) if self.camera is not None else zeros
        h_sonar = self.sonar(sonar) if self.sonar is not None else zeros
        # One dtype for the concatenation (autocast may leave the branches in different dtypes).
        dtype = h_proprio.dtype
        h_camera, h_sonar = h_camera.to(dtype), h_sonar.to(dtype)
        if self.explicit_masks:
            m = mask.to(dtype)
            fused_in = torch.cat([m[:, 0:1] * h_camera, m[:, 1:2] * h_sonar, m[:, 2:3] * h_proprio, m], dim=1)
        else:
            fused_in = torch.cat([h_camera, h_sonar, h_proprio], dim=1)
        return EncoderOutput(self.fusion(fused_in), h_camera, h_sonar)
