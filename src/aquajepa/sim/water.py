"""Water: Jerlov optical properties (Stonefish convention) and the uniform current.

Stonefish's ``water jerlov="t"`` takes t in [0, 1] (0 = Jerlov I, 1 = Jerlov 9C) and interpolates
a 64-entry RGB table of absorption a and scattering b (1/m). We keep the values decoded from that
table at the paper's settings (``shared/REFERENCE.md``) as anchors and interpolate log a and log b
piecewise-linearly in t between them. The t = 0 anchor is our choice (absorption as at 0.10, the
clearest scattering halved), documented in docs/simulator.md.
"""

from __future__ import annotations

import math

import numpy as np

# t -> (a_R, a_G, a_B), (b_R, b_G, b_B) in 1/m.
_JERLOV_ANCHORS: tuple[tuple[float, tuple[float, float, float], tuple[float, float, float]], ...] = (
    (0.00, (0.461, 0.0622, 0.0215), (0.0006, 0.00125, 0.00275)),
    (0.10, (0.461, 0.0622, 0.0220), (0.0012, 0.0025, 0.0055)),
    (0.15, (0.461, 0.0622, 0.0229), (0.0099, 0.0126, 0.0177)),
    (0.20, (0.461, 0.0623, 0.0236), (0.0308, 0.0382, 0.0500)),
    (0.25, (0.461, 0.0623, 0.0242), (0.0739, 0.0972, 0.1328)),
    (1.00, (0.621, 0.348, 1.055), (2.17, 3.12, 4.56)),
)
_T = np.array([row[0] for row in _JERLOV_ANCHORS])
_LOG_A = np.log(np.array([row[1] for row in _JERLOV_ANCHORS]))
_LOG_B = np.log(np.array([row[2] for row in _JERLOV_ANCHORS]))


def check_jerlov(t: float, field: str = "jerlov") -> float:
    """Validate a Jerlov coefficient; raises ValueError naming ``field`` if not in [0, 1]."""
    try:
        value = float(t)
    except (TypeError, ValueError):
        value = math.nan
    if not math.isfinite(value) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{field} must be a number in [0, 1] (0 = Jerlov I, 1 = Jerlov 9C), got {t!r}")
    return value


def jerlov_coefficients(t: float) -> tuple[np.ndarray, np.ndarray]:
    """Absorption a and scattering b (each (3,) RGB, 1/m) for Jerlov coefficient t in [0, 1]."""
    t = check_jerlov(t)
    a = np.exp([np.interp(t, _T, _LOG_A[:, c]) for c in range(3)])
    b = np.exp([np.interp(t, _T, _LOG_B[:, c]) for c in range(3)])
    return a, b


def current_vector(speed: float, heading: float) -> np.ndarray:
    """World-frame water velocity (3,) m/s for a horizontal current of ``speed`` m/s flowing
    towards ``heading`` rad (counter-clockwise from east)."""
    return np.array([speed * math.cos(heading), speed * math.sin(heading), 0.0])
