"""Model inputs from observations, and causal K-step training windows over an episode store.

A window starting at tick ``t`` holds ``o_t``, the commands ``u_t .. u_{t+K-1}``, the physical
time ``dt = time[t+K] - time[t]`` and ``o_{t+K}`` (observed after the K-th command), plus the
targets ``target_dv = v_{t+K} - v_t`` (DVL velocity) and the 32-bin sonar profile of
``o_{t+K}``. Windows never cross episodes and a split's dataset reads only that split's episodes.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from aquajepa.data.store import EpisodeStore
from aquajepa.facts import ACTION_DIM, DVL_VELOCITY, MASK_FIELDS, PROPRIO_DIM, SONAR_PROFILE_BINS

DEFAULT_IMAGE_SIZE = (96, 128)
_STD_FLOOR = 1e-6  # keeps normalization finite for channels constant over a split


def _flatten_leading(arr: np.ndarray, trailing: int, name: str) -> np.ndarray:
    arr = np.asarray(arr)
    if arr.ndim < trailing:
        raise ValueError(f"{name} must have at least {trailing} dims, got shape {arr.shape}")
    return arr.reshape(-1, *arr.shape[arr.ndim - trailing:])


def _resize(images, size: tuple[int, int]):
    """Bilinear (antialiased when shrinking) resize of a float tensor (B, C, h, w) -> (B, C, H, W)."""
    import torch.nn.functional as F

    if tuple(images.shape[-2:]) == tuple(size):
        return images
    shrink = images.shape[-2] > size[0] or images.shape[-1] > size[1]
    return F.interpolate(images, size=size, mode="bilinear", align_corners=False, antialias=shrink)


def camera_to_model_uint8(camera: np.ndarray, image_size: tuple[int, int]):
    """Camera uint8 (..., h, w, 3) -> uint8 tensor (B, 3, H, W) at model size (rounded after resizing).

    Rounding back to uint8 lets the training cache hold camera bytes while staying identical to
    what :func:`observation_to_tensors` feeds the model online.
    """
    import torch

    cam = _flatten_leading(camera, 3, "camera")
    if cam.dtype != np.uint8 or cam.shape[-1] != 3:
        raise ValueError(f"camera must be uint8 (..., h, w, 3), got {cam.dtype} {cam.shape}")
    if tuple(cam.shape[1:3]) == tuple(image_size):  # numpy copy: no torch thread pool for a plain transpose
        return torch.from_numpy(np.ascontiguousarray(cam.transpose(0, 3, 1, 2)))
    return camera_tensor_to_model(torch.from_numpy(np.ascontiguousarray(cam)).permute(0, 3, 1, 2), image_size)


def camera_tensor_to_model(camera, image_size: tuple[int, int]):
    """uint8 tensor (B, 3, h, w) -> uint8 tensor (B, 3, H, W): resized and rounded (torch only, so
    the ONNX export traces the same conversion into the deployed encoder)."""
    import torch

    if tuple(camera.shape[-2:]) == tuple(image_size):
        return camera
    return _resize(camera.float(), image_size).round().clamp(0, 255).to(torch.uint8)


def camera_uint8_to_unit(camera: np.ndarray) -> np.ndarray:
    """uint8 camera bytes (any shape) -> float32 in [0, 1] (x / 255, correctly rounded).

    Done in numpy: on a busy 2-core machine torch's threaded elementwise kernels were ~50x slower
    for these sizes, and both the window path and the closed loop use this one function.
    """
    return np.divide(camera, np.float32(255.0), dtype=np.float32)


def sonar_to_model(sonar: np.ndarray, image_size: tuple[int, int]):
    """Sonar float (..., beams, bins) in [0, 1] -> float32 tensor (B, 1, H, W) at model size."""
    import torch

    son = _flatten_leading(sonar, 2, "sonar")
    return sonar_tensor_to_model(torch.from_numpy(np.ascontiguousarray(son, dtype=np.float32)), image_size)


def sonar_tensor_to_model(sonar, image_size: tuple[int, int]):
    """float32 tensor (B, beams, bins) -> (B, 1, H, W) at model size (torch only: the ONNX export traces it)."""
    return _resize(sonar.unsqueeze(1), image_size).contiguous()


def observation_to_tensors(obs: Mapping[str, Any], image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE) -> dict:
    """The one conversion from observations to model inputs (training windows and closed loop).

    ``obs``: numpy ``camera`` uint8 (..., h, w, 3), ``sonar`` float32 (..., beams, bins) in [0, 1],
    ``proprio`` (..., 15), ``mask`` (..., 3); no leading axis means a batch of one, several are
    flattened into B. Returns float32 tensors ``camera`` (B, 3, H, W) in [0, 1], ``sonar``
    (B, 1, H, W), ``proprio`` (B, 15) in physical units, ``mask`` (B, 3).
    """
    import torch

    missing = [k for k in ("camera", "sonar", "proprio", "mask") if k not in obs]
    if missing:
        raise ValueError(f"observation lacks {missing} (camera, sonar, proprio and mask are required)")
    camera = torch.from_numpy(camera_uint8_to_unit(camera_to_model_uint8(obs["camera"], image_size).numpy()))
    sonar = sonar_to_model(obs["sonar"], image_size)
    proprio = torch.from_numpy(_flatten_leading(obs["proprio"], 1, "proprio").astype(np.float32, copy=True))
    mask = torch.from_numpy(_flatten_leading(obs["mask"], 1, "mask").astype(np.float32, copy=True))
    if proprio.shape[-1] != PROPRIO_DIM or mask.shape[-1] != len(MASK_FIELDS):
        raise ValueError(f"proprio must be (..., 15) and mask (..., 3), got {tuple(proprio.shape)}, "
                         f"{tuple(mask.shape)}")
    sizes = {camera.shape[0], sonar.shape[0], proprio.shape[0], mask.shape[0]}
    if len(sizes) != 1:
        raise ValueError(f"observation fields disagree on batch size: {sorted(sizes)}")
    return {"camera": camera, "sonar": sonar, "proprio": proprio, "mask": mask}


def sonar_profile(sonar: np.ndarray, bins: int = SONAR_PROFILE_BINS) -> np.ndarray:
    """Range-intensity profile: mean over beams, then adaptive average pooling over range.

    ``sonar`` (..., beams, range_bins) -> float32 (..., ``bins``); pooling as
    ``torch.nn.functional.adaptive_avg_pool1d``.
    """
    import torch
    import torch.nn.functional as F

    son = np.asarray(sonar, dtype=np.float32)
    lead = son.shape[:-2]
    over_range = torch.from_numpy(np.ascontiguousarray(son.mean(axis=-2))).reshape(-1, 1, son.shape[-1])
    return F.adaptive_avg_pool1d(over_range, bins).reshape(*lead, bins).numpy()


class WindowDataset:
    """Causal K-step windows of one split, decoded once into RAM at model image size.

    Items are the window dict of ``docs/interfaces.md`` without the batch axis; :meth:`get_batch`
    returns the batched dict directly (much cheaper than collating single items). Attributes:
    ``proprio_mean``, ``proprio_std`` (15,) float32 over the split's frames; ``episode_ids``;
    ``windows`` (N, 2) int64 of (episode index, start tick).

    Raises :class:`~aquajepa.data.store.IncompleteStoreError` naming the planned episodes (of any
    split) that are missing or incomplete, and :class:`~aquajepa.data.store.EpisodeReadError` naming
    an episode of the split whose arrays fail their checksums (with ``verify``).
    """

    def __init__(self, store_path: str | os.PathLike[str], split: str, image_size: tuple[int, int] = DEFAULT_IMAGE_SIZE,
                 horizon: int = 5, verify: bool = True):
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        self.store = EpisodeStore.open(store_path)
        # A store lacking planned episodes (an interrupted or broken collect) is refused, naming them,
        # rather than silently trained or evaluated on the rest; damaged chunks fail their CRC below.
        self.store.require_complete()
        self.split = split
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.horizon = int(horizon)
        self.episode_ids = self.store.episode_ids(split)
        if not self.episode_ids:
            raise ValueError(f"{store_path}: split {split!r} has no finished episodes")
        lengths = [int(self.store.episode_attrs(e)["num_ticks"]) for e in self.episode_ids]
        total = int(np.sum(lengths))
        height, width = self.image_size
        # Held (frames, H, W, 3): batches come out channels-last, the layout the CPU encoder runs in,
        # so the model makes no layout copy of the images (shape stays (B, 3, H, W)).
        self._camera = np.empty((total, height, width, 3), np.uint8)
        self._sonar = np.empty((total, 1, height, width), np.float32)
        self._profile = np.empty((total, SONAR_PROFILE_BINS), np.float32)
        self._proprio = np.empty((total, PROPRIO_DIM), np.float32)
        self._mask = np.empty((total, len(MASK_FIELDS)), np.float32)
        self._dvl_valid = np.empty((total,), np.float32)
        self._commands = np.empty((total, ACTION_DIM), np.float32)
        self._time = np.empty((total,), np.float64)
        starts, offset = [], 0
        for index, (eid, length) in enumerate(zip(self.episode_ids, lengths, strict=True)):
            arrays = self.store.read_arrays(
                eid, ["camera", "sonar", "proprio", "mask", "dvl_valid", "commands", "time"], verify=verify)
            frames = slice(offset, offset + length)
            self._camera[frames] = camera_to_model_uint8(arrays["camera"], self.image_size).numpy().transpose(0, 2, 3, 1)
            self._sonar[frames] = sonar_to_model(arrays["sonar"], self.image_size).numpy()
            self._profile[frames] = sonar_profile(arrays["sonar"])
            self._proprio[frames] = arrays["proprio"]
            self._mask[frames] = arrays["mask"]
            self._dvl_valid[frames] = arrays["dvl_valid"]
            self._commands[frames] = arrays["commands"]
            self._time[frames] = arrays["time"]
            ticks = np.arange(max(0, length - self.horizon))
            starts.append(np.stack([np.full_like(ticks, index), ticks, offset + ticks], axis=1))
            offset += length
        table = np.concatenate(starts).astype(np.int64)
        self.windows = table[:, :2]
        self._start = table[:, 2]
        proprio64 = self._proprio.astype(np.float64)  # pressure is ~1e4 Pa: accumulate in double
        self.proprio_mean = proprio64.mean(axis=0).astype(np.float32)
        self.proprio_std = np.maximum(proprio64.std(axis=0), _STD_FLOOR).astype(np.float32)
        self.num_frames = total

    def __len__(self) -> int:
        return int(self._start.shape[0])

    def get_batch(self, indices: Sequence[int] | np.ndarray) -> dict:
        """Windows ``indices`` as the batched dict of tensors (B leading)."""
        import torch

        idx = np.asarray(indices, dtype=np.int64)
        if idx.ndim != 1:
            raise ValueError(f"indices must be 1-D, got shape {idx.shape}")
        if idx.size and (idx.min() < -len(self) or idx.max() >= len(self)):
            raise IndexError(f"window index out of range for {len(self)} windows")
        now = self._start[idx]
        future = now + self.horizon
        steps = now[:, None] + np.arange(self.horizon)[None, :]
        velocity = self._proprio[:, DVL_VELOCITY]

        def tensor(array: np.ndarray):
            return torch.from_numpy(np.ascontiguousarray(array))

        def camera(frames: np.ndarray):  # (B, H, W, 3) uint8 -> (B, 3, H, W) float32, channels-last
            return tensor(camera_uint8_to_unit(self._camera[frames])).permute(0, 3, 1, 2)

        return {
            "camera": camera(now),
            "future_camera": camera(future),
            "sonar": tensor(self._sonar[now]),
            "future_sonar": tensor(self._sonar[future]),
            "proprio": tensor(self._proprio[now]),
            "future_proprio": tensor(self._proprio[future]),
            "mask": tensor(self._mask[now]),
            "future_mask": tensor(self._mask[future]),
            "dvl_valid": tensor(self._dvl_valid[now]),
            "future_dvl_valid": tensor(self._dvl_valid[future]),
            "actions": tensor(self._commands[steps]),
            "dt": tensor((self._time[future] - self._time[now]).astype(np.float32)[:, None]),
            "target_dv": tensor(velocity[future] - velocity[now]),
            "target_sonar_profile": tensor(self._profile[future]),
        }

    def __getitem__(self, index: int | Sequence[int] | np.ndarray) -> dict:
        """One window (no batch axis) for an int; the batched dict for a sequence of indices."""
        if isinstance(index, (int, np.integer)):
            batch = self.get_batch([int(index)])
            return {key: value[0] for key, value in batch.items()}
        return self.get_batch(index)

    def batch_loader(self, batch_size: int = 64, shuffle: bool = True, seed: int = 0, drop_last: bool = False,
                     num_workers: int = 0):
        """A torch DataLoader yielding batched dicts through :meth:`get_batch` (no per-item collate).

        Per-item loading with the default collate is much slower (stacking 14 tensors per sample);
        this sampler hands whole index lists to the dataset instead.
        """
        import torch
        from torch.utils.data import BatchSampler, DataLoader, RandomSampler, SequentialSampler

        generator = torch.Generator().manual_seed(seed)
        sampler = RandomSampler(self, generator=generator) if shuffle else SequentialSampler(self)
        return DataLoader(self, batch_size=None, sampler=BatchSampler(sampler, batch_size, drop_last),
                          num_workers=num_workers)

    def iter_batches(self, batch_size: int = 64, shuffle: bool = True, seed: int = 0,
                     drop_last: bool = False) -> Iterator[dict]:
        """Yield batched dicts over all windows once (seeded shuffle when ``shuffle``)."""
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        order = np.random.default_rng(seed).permutation(len(self)) if shuffle else np.arange(len(self))
        stop = len(order) - (len(order) % batch_size if drop_last else 0)
        for begin in range(0, stop, batch_size):
            yield self.get_batch(order[begin:begin + batch_size])
