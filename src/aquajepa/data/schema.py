"""The episode schema: one 10 Hz action-labelled multimodal recording, and its fail-closed checks.

An :class:`Episode` holds ``T`` control ticks. Tick ``k`` pairs the observation ``o_k`` taken at
``time[k]`` with the command ``u_k`` that was in force during ``[time[k], time[k] + dt)``. The
observation after the last command is not stored (it has no command of its own).

Arrays (``T`` ticks; camera ``H x W``; sonar ``beams x bins``):

======================  =======================  =============================================
name                    dtype, shape             meaning
======================  =======================  =============================================
``time``                float64 (T,)             tick times, s (the control schedule)
``stamps/<stream>``     float64 (T,)             sample time of each stream at each tick, s
``camera``              uint8 (T, H, W, 3)       RGB
``sonar``               float32 (T, beams, bins) raw FLS polar intensity in [0, 1]
``proprio``             float32 (T, 15)          see :data:`PROPRIO_FIELDS`
``mask``                float32 (T, 3)           camera, sonar, proprio valid (0 or 1)
``dvl_valid``           bool (T,)                DVL bottom lock
``commands``            float32 (T, 8)           thruster commands in [-1, 1]
``privileged/*``        see PRIVILEGED_FIELDS    odometry, never a model input (optional)
======================  =======================  =============================================

Streams with their own timestamps: :data:`STREAMS`. Schema changes bump :data:`SCHEMA_VERSION`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from aquajepa.facts import (  # noqa: F401  (the proprio layout, re-exported: part of the schema)
    ACTION_DIM,
    CONTROL_DT,
    DVL_VELOCITY,
    MASK_FIELDS,
    PROPRIO_DIM,
    PROPRIO_FIELDS,
)

SCHEMA_VERSION = 1
STREAMS = ("camera", "sonar", "imu", "dvl", "pressure", "command")
PRIVILEGED_FIELDS = {  # name -> (per-tick shape, dtype); world frame ENU except angular velocity (body FLU)
    "position": ((3,), np.float64),          # m
    "quaternion": ((4,), np.float64),        # body -> world, w x y z
    "velocity": ((3,), np.float64),          # m/s
    "angular_velocity": ((3,), np.float64),  # rad/s, body
    "min_clearance": ((), np.float64),       # m, hull to nearest obstacle (simulator only)
    "collision": ((), np.bool_),             # any contact during the tick (simulator only)
}
# Default allowed |stamp - tick time| and |tick spacing - dt|, s. Half a period: a sample
# can only belong to one slot, so a dropped or duplicated sample cannot pass unnoticed.
DEFAULT_STAMP_TOLERANCE = 0.5 * CONTROL_DT


class EpisodeRejected(ValueError):
    """An episode failed a fail-closed check; the message names the cause (stream, tick, time)."""


@dataclasses.dataclass
class Episode:
    """One recording. Shapes in the module docstring; ``attrs`` must be JSON-serializable.

    ``attrs`` carries at least ``episode_id``; the collector adds ``scenario``
    (``Scenario.to_dict()``), ``source`` and ``sensors``.
    """

    time: np.ndarray
    stamps: dict[str, np.ndarray]
    camera: np.ndarray
    sonar: np.ndarray
    proprio: np.ndarray
    mask: np.ndarray
    dvl_valid: np.ndarray
    commands: np.ndarray
    privileged: dict[str, np.ndarray] | None = None
    attrs: dict[str, Any] = dataclasses.field(default_factory=dict)
    control_dt: float = CONTROL_DT
    stamp_tolerance: float = DEFAULT_STAMP_TOLERANCE

    @property
    def episode_id(self) -> str:
        return str(self.attrs.get("episode_id", ""))

    @property
    def num_ticks(self) -> int:
        return int(np.asarray(self.time).shape[0])

    @property
    def duration(self) -> float:
        """Seconds covered by the commands: last tick + one control period - first tick."""
        return float(self.time[-1] - self.time[0] + self.control_dt) if self.num_ticks else 0.0

    def arrays(self) -> dict[str, np.ndarray]:
        """Every array under its store path (``stamps/camera``, ``privileged/position``, ...)."""
        out = {name: getattr(self, name) for name in MODEL_ARRAYS}
        out["time"] = self.time
        out.update({f"stamps/{s}": v for s, v in self.stamps.items()})
        if self.privileged is not None:
            out.update({f"privileged/{k}": v for k, v in self.privileged.items()})
        return out


MODEL_ARRAYS = ("camera", "sonar", "proprio", "mask", "dvl_valid", "commands")
EXPECTED_DTYPES = {
    "time": np.float64, "camera": np.uint8, "sonar": np.float32, "proprio": np.float32,
    "mask": np.float32, "dvl_valid": np.bool_, "commands": np.float32,
}


def _reject(episode_id: str, message: str) -> EpisodeRejected:
    prefix = f"episode {episode_id!r}: " if episode_id else ""
    return EpisodeRejected(prefix + message)


def _first_bad(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def validate_episode(episode: Episode) -> None:
    """Fail-closed schema check of ``episode``; raises :class:`EpisodeRejected` naming the cause.

    Checks, in order: every stream present; dtypes and shapes; equal tick counts (a dropped
    sample shows as a short stream, located by its stamps); finite values; timestamps
    non-decreasing (ticks strictly increasing); tick spacing within ``control_dt +- min(tol, dt/2)``;
    every stream stamp within ``stamp_tolerance`` of its tick; commands in [-1, 1]; sonar in [0, 1]; masks in {0, 1}.
    """
    eid = episode.episode_id
    tol = float(episode.stamp_tolerance)
    dt = float(episode.control_dt)
    if not (dt > 0 and tol >= 0):
        raise _reject(eid, f"control_dt={dt} and stamp_tolerance={tol} must be > 0 and >= 0")
    # Tick spacing may jitter by at most half a period, whatever the (import) stamp tolerance.
    spacing_tol = min(tol, 0.5 * dt)

    for name in ("time", *MODEL_ARRAYS):
        if getattr(episode, name) is None:
            raise _reject(eid, f"missing stream {name!r}")
    missing = [s for s in STREAMS if s not in (episode.stamps or {}) or episode.stamps[s] is None]
    if missing:
        raise _reject(eid, f"missing stream timestamps {missing} (required: {list(STREAMS)})")
    extra = sorted(set(episode.stamps) - set(STREAMS))
    if extra:
        raise _reject(eid, f"unknown stamp streams {extra}")

    time = np.asarray(episode.time)
    if time.ndim != 1 or time.shape[0] < 1:
        raise _reject(eid, f"time must be a non-empty 1-D array, got shape {time.shape}")
    num_ticks = time.shape[0]
    for name, dtype in EXPECTED_DTYPES.items():
        arr = np.asarray(getattr(episode, name))
        if arr.dtype != dtype:
            raise _reject(eid, f"{name} has dtype {arr.dtype}, schema requires {np.dtype(dtype)}")
    for stream, stamps in episode.stamps.items():
        if np.asarray(stamps).dtype != np.float64 or np.asarray(stamps).ndim != 1:
            raise _reject(eid, f"stamps/{stream} must be float64 (T,), got {np.asarray(stamps).dtype}"
                               f" {np.asarray(stamps).shape}")

    expected_tail = {"proprio": (PROPRIO_DIM,), "mask": (len(MASK_FIELDS),), "dvl_valid": (),
                     "commands": (ACTION_DIM,)}
    for name, tail in expected_tail.items():
        shape = np.asarray(getattr(episode, name)).shape
        if shape[1:] != tail:
            raise _reject(eid, f"{name} has shape {shape}, schema requires (T, {', '.join(map(str, tail))})"
                          .replace(", )", ")"))
    if episode.camera.ndim != 4 or episode.camera.shape[-1] != 3:
        raise _reject(eid, f"camera has shape {episode.camera.shape}, schema requires (T, H, W, 3)")
    if episode.sonar.ndim != 3:
        raise _reject(eid, f"sonar has shape {episode.sonar.shape}, schema requires (T, beams, bins)")

    # Per-stream sample counts; a short stream is a dropped sample, located through its stamps.
    for stream, stamps in episode.stamps.items():
        _check_count(eid, f"stamps/{stream}", np.asarray(stamps), time, tol)
    for name in MODEL_ARRAYS:
        arr = np.asarray(getattr(episode, name))
        if arr.shape[0] != num_ticks:
            raise _reject(eid, f"{name} has {arr.shape[0]} samples for {num_ticks} ticks (dropped sample)")

    for name, arr in episode.arrays().items():
        arr = np.asarray(arr)
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            bad = np.argwhere(~np.isfinite(arr))[0]
            tick = int(bad[0]) if arr.ndim else 0
            at = f" at t={time[tick]:.3f} s" if tick < num_ticks else ""
            raise _reject(eid, f"non-finite value (NaN/Inf) in {name} at tick {tick}{at}")

    steps = np.diff(time)
    if (steps <= 0).any():
        k = _first_bad(steps <= 0) + 1
        raise _reject(eid, f"non-monotonic timestamp in time at tick {k}: {time[k]:.6f} s after {time[k - 1]:.6f} s")
    off = np.abs(steps - dt) > spacing_tol + 1e-9
    if off.any():
        k = _first_bad(off) + 1
        raise _reject(eid, f"out-of-schedule tick {k} at t={time[k]:.3f} s: spacing {steps[k - 1]:.4f} s, "
                           f"expected {dt} +- {spacing_tol} s")
    for stream in STREAMS:
        stamps = np.asarray(episode.stamps[stream])
        back = np.diff(stamps) < 0
        if back.any():
            k = _first_bad(back) + 1
            raise _reject(eid, f"non-monotonic timestamp in {stream} at tick {k}: {stamps[k]:.6f} s after "
                               f"{stamps[k - 1]:.6f} s")
        late = np.abs(stamps - time) > tol + 1e-9
        if late.any():
            k = _first_bad(late)
            raise _reject(eid, f"out-of-schedule {stream} sample at tick {k}: stamp {stamps[k]:.4f} s for tick "
                               f"t={time[k]:.4f} s (tolerance {tol} s)")

    cmd = episode.commands
    if (np.abs(cmd) > 1.0).any():
        k = int(np.argwhere(np.abs(cmd) > 1.0)[0][0])
        raise _reject(eid, f"commands outside [-1, 1] at tick {k} (t={time[k]:.3f} s)")
    if episode.sonar.size and (episode.sonar.min() < 0.0 or episode.sonar.max() > 1.0):
        raise _reject(eid, "sonar intensity outside [0, 1]")
    if not np.isin(episode.mask, (0.0, 1.0)).all():
        raise _reject(eid, "mask values must be 0 or 1")

    if episode.privileged is not None:
        unknown = sorted(set(episode.privileged) - set(PRIVILEGED_FIELDS))
        if unknown:
            raise _reject(eid, f"unknown privileged arrays {unknown}")
        for key, arr in episode.privileged.items():
            arr = np.asarray(arr)
            tail, dtype = PRIVILEGED_FIELDS[key]
            if arr.shape != (num_ticks, *tail) or arr.dtype != dtype:
                raise _reject(eid, f"privileged/{key} must be {np.dtype(dtype)} {(num_ticks, *tail)}, "
                                   f"got {arr.dtype} {arr.shape}")


def _check_count(eid: str, name: str, stamps: np.ndarray, time: np.ndarray, tol: float) -> None:
    """Reject a stream whose sample count differs from the tick count, naming the missing slot."""
    if stamps.shape[0] == time.shape[0]:
        return
    n = min(stamps.shape[0], time.shape[0])
    off = np.flatnonzero(np.abs(stamps[:n] - time[:n]) > tol + 1e-9)
    slot = int(off[0]) if off.size else n
    at = time[slot] if slot < time.shape[0] else time[-1]
    kind = "dropped" if stamps.shape[0] < time.shape[0] else "extra"
    raise _reject(eid, f"{kind} {name.split('/')[-1]} sample near tick {slot} (t={at:.3f} s): "
                       f"{stamps.shape[0]} samples for {time.shape[0]} ticks")


def episode_attrs_to_json(attrs: Mapping[str, Any]) -> dict[str, Any]:
    """Round ``attrs`` through JSON types (tuples -> lists, numpy scalars -> Python)."""
    import json

    return json.loads(json.dumps(dict(attrs), default=_json_default))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"attribute value of type {type(value).__name__} is not JSON-serializable")
