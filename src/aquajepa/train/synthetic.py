"""A small in-memory window dataset in which the commands really cause the future.

For tests, benchmarks and smoke runs of the trainer without the simulator. Each window has a
current body velocity v0 and K commands u; the velocity change is ``dv = G mean_k(u) + noise``
for a fixed 3 x 8 gain G; the future camera and sonar images are the current ones shifted by the
displacement the velocity produces, so the future observation depends on the commands. About a
fifth of the windows have near-zero commands; the future IMU reading responds to the last
command and about a tenth have no DVL lock.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from aquajepa.facts import ACTION_DIM, DVL_PROPRIO_INDICES, HORIZON, SONAR_PROFILE_BINS

PIXELS_PER_METRE = 150.0  # image shift (px) per metre of horizontal displacement


def _textures(count: int, channels: int, height: int, width: int, generator: torch.Generator) -> torch.Tensor:
    """Smooth random textures (count, channels, height, width) in [0, 1]."""
    coarse = torch.rand(count, channels, max(height // 6, 2), max(width // 6, 2), generator=generator)
    return F.interpolate(coarse, size=(height, width), mode="bilinear", align_corners=False)


def _shifted_crops(texture: torch.Tensor, rows: torch.Tensor, cols: torch.Tensor, height: int, width: int
                   ) -> torch.Tensor:
    """Crops (N, C, height, width) of texture (N, C, H', W') at integer offsets rows/cols (N,)."""
    return torch.stack([t[:, r:r + height, c:c + width] for t, r, c in zip(texture, rows.tolist(), cols.tolist(),
                                                                          strict=True)])


def sonar_profile(sonar: torch.Tensor, bins: int = SONAR_PROFILE_BINS) -> torch.Tensor:
    """(N, bins) profile of (N, 1, beams, range) sonar images: mean over beams, range pooled."""
    return F.adaptive_avg_pool1d(sonar.mean(dim=2), bins).squeeze(1)


class SyntheticWindowDataset(torch.utils.data.Dataset):
    """``count`` windows of (height, width) images, deterministic for ``seed``.

    Items are the window dict of docs/interfaces.md without the batch axis; ``proprio_mean`` and
    ``proprio_std`` are (15,) float32. ``velocity_gain`` (3, 8) is G.
    """

    def __init__(self, count: int = 256, image_size: tuple[int, int] = (24, 32), seed: int = 0,
                 horizon: int = HORIZON, velocity_noise: float = 0.002) -> None:
        if count < 1:
            raise ValueError(f"count must be >= 1, got {count}")
        height, width = image_size
        g = torch.Generator().manual_seed(seed)
        self.velocity_gain = torch.randn(3, ACTION_DIM, generator=torch.Generator().manual_seed(1234)) * 0.3
        amplitude = torch.where(torch.rand(count, generator=g) < 0.2, 0.01, 0.2 + 0.25 * torch.rand(count, generator=g))
        actions = (torch.rand(count, horizon, ACTION_DIM, generator=g) * 2 - 1) * amplitude[:, None, None]
        actions = actions.clamp(-1, 1)
        v0 = torch.randn(count, 3, generator=g) * 0.05
        dv = actions.mean(dim=1) @ self.velocity_gain.T + velocity_noise * torch.randn(count, 3, generator=g)
        dt = 0.5 + 0.02 * torch.randn(count, 1, generator=g)

        # Displacements over the window (px): drift from v0 plus half the change from the commands.
        margin = 8
        shift = ((v0 + 0.5 * dv)[:, :2] * PIXELS_PER_METRE * dt).round().clamp(-margin, margin).long()
        base_r = torch.full((count,), margin)
        base_c = torch.full((count,), margin)
        camera_tex = _textures(count, 3, height + 2 * margin, width + 2 * margin, g)
        sonar_tex = _textures(count, 1, height + 2 * margin, width + 2 * margin, g)
        camera = _shifted_crops(camera_tex, base_r, base_c, height, width)
        future_camera = _shifted_crops(camera_tex, base_r + shift[:, 1], base_c + shift[:, 0], height, width)
        sonar = _shifted_crops(sonar_tex, base_r, base_c, height, width)
        future_sonar = _shifted_crops(sonar_tex, base_r, base_c + shift[:, 0], height, width)

        def proprio_for(velocity: torch.Tensor, last_command: torch.Tensor) -> torch.Tensor:
            # The IMU responds to the command being applied: specific force ~ thrust, and a yaw
            # rate; this is where the commands leave the strongest trace in the observation.
            response = last_command @ self.velocity_gain.T
            gyro = 0.02 * torch.randn(count, 3, generator=g) + 2.0 * response.roll(1, dims=1)
            accel = torch.tensor([0.0, 0.0, 9.81]) + 0.05 * torch.randn(count, 3, generator=g) + 4.0 * response
            quat = F.normalize(torch.tensor([1.0, 0.0, 0.0, 0.0]) + 0.02 * torch.randn(count, 4, generator=g), dim=1)
            pressure = 2.0e4 + 500.0 * torch.randn(count, 1, generator=g)
            altitude = 2.0 + 0.3 * torch.randn(count, 1, generator=g)
            return torch.cat([velocity, gyro, accel, quat, pressure, altitude], dim=1)

        dvl_valid = (torch.rand(count, generator=g) > 0.1).float()
        future_dvl_valid = (torch.rand(count, generator=g) > 0.1).float()
        proprio = proprio_for(v0, torch.zeros(count, ACTION_DIM))
        future_proprio = proprio_for(v0 + dv, actions[:, -1])
        dvl = list(DVL_PROPRIO_INDICES)
        proprio[:, dvl] *= dvl_valid[:, None]
        future_proprio[:, dvl] *= future_dvl_valid[:, None]
        both_valid = (dvl_valid * future_dvl_valid)[:, None]
        # Camera images channels-last, as WindowDataset delivers them (the CPU encoder's layout).
        camera, future_camera = (t.contiguous(memory_format=torch.channels_last) for t in (camera, future_camera))
        self.tensors = {
            "camera": camera, "future_camera": future_camera, "sonar": sonar, "future_sonar": future_sonar,
            "proprio": proprio, "future_proprio": future_proprio,
            "mask": torch.ones(count, 3), "future_mask": torch.ones(count, 3),
            "dvl_valid": dvl_valid, "future_dvl_valid": future_dvl_valid,
            "actions": actions, "dt": dt,
            "target_dv": (future_proprio[:, :3] - proprio[:, :3]) * both_valid,
            "target_sonar_profile": sonar_profile(future_sonar),
        }
        self.count = count
        valid_rows = proprio[dvl_valid > 0]
        self.proprio_mean = valid_rows.mean(dim=0)
        self.proprio_std = valid_rows.std(dim=0)

    def __len__(self) -> int:
        return self.count

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        return {k: v[index] for k, v in self.tensors.items()}

    def get_batch(self, indices) -> dict[str, torch.Tensor]:
        """Windows ``indices`` (sequence or array of ints) as a batched dict (B leading)."""
        index = torch.as_tensor(indices, dtype=torch.long)
        return {k: v[index] for k, v in self.tensors.items()}
