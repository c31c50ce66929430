"""Quaternion helpers, the only ones in the package: unit quaternions ordered w, x, y, z (body -> world).

Used by the simulator's physics loop (:func:`rotation_entries` on scalars), the closed loop
(:func:`quaternion_to_matrix`, goal in the body frame), the collector's safety layer
(:func:`yaw_from_quaternion`) and the ROS bag importer's frame conversions
(:func:`quaternion_multiply`, :func:`quaternion_rotate`). Frames: world ENU, body FLU.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np


def rotation_entries(w: Any, x: Any, y: Any, z: Any) -> tuple[Any, ...]:
    """Row-major entries (9,) of the body->world rotation of a unit quaternion.

    Works elementwise on Python/NumPy scalars (the physics loop: no array allocation per substep)
    and on arrays alike; the quaternion is not normalized here.
    """
    return (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y))


def quaternion_to_matrix(quaternion: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) body->world from quaternions (..., 4) w, x, y, z (normalized first)."""
    q = np.asarray(quaternion, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    entries = rotation_entries(*np.moveaxis(q, -1, 0))
    return np.stack([np.stack(entries[row:row + 3], -1) for row in (0, 3, 6)], -2)


def yaw_from_quaternion(q_wxyz: Sequence[float]) -> float:
    """Heading (rad, CCW from +x east) of one body->world quaternion w, x, y, z."""
    w, x, y, z = (float(v) for v in q_wxyz)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions (..., 4) in w, x, y, z order."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, float), -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def quaternion_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors (..., 3) by unit quaternions (..., 4) w, x, y, z."""
    qv = np.concatenate([np.zeros((*np.shape(v)[:-1], 1)), v], axis=-1)
    conj = np.asarray(q, float) * np.array([1.0, -1.0, -1.0, -1.0])
    return quaternion_multiply(quaternion_multiply(q, qv), conj)[..., 1:]
