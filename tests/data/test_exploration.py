"""Exploration policy: seeded, covers every axis and temporal profile, recovers from danger."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aquajepa.data.collect import nearest_obstacle_away
from aquajepa.data.exploration import (
    PRIMITIVES,
    PROFILES,
    ExplorationConfig,
    ExplorationPolicy,
    SafetyState,
    recovery_wrench,
    segment_profile,
)
from aquajepa.sim.frames import yaw_from_quaternion


def _safe_state(**changes):
    base = {"position": np.array([0.0, 0.0, -2.0]), "yaw": 0.0, "clearance": 5.0,
            "away_from_obstacle": np.array([1.0, 0.0]), "seabed_z": -5.0, "home": np.array([0.0, 0.0, -2.0])}
    base.update(changes)
    return SafetyState(**base)


def test_policy_is_seeded_and_commands_are_valid():
    def run(seed):
        policy = ExplorationPolicy(seed)
        return np.stack([policy.act(_safe_state()) for _ in range(300)])

    a, b, c = run(1), run(1), run(2)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert a.dtype == np.float32 and a.shape == (300, 8) and np.abs(a).max() <= 1.0


def test_exploration_covers_axes_mixtures_profiles_and_amplitudes():
    primitives, profiles, wrenches, amplitudes = set(), set(), [], []
    for seed in range(6):
        policy = ExplorationPolicy(seed)
        amplitudes.append(policy.amplitude)
        for _ in range(300):
            wrenches.append(policy.exploratory_wrench())
            primitives.add(policy.last_segment[0])
            profiles.add(policy.last_segment[1])
    w = np.stack(wrenches)
    assert primitives == set(PRIMITIVES) and profiles == set(PROFILES)
    for axis in (0, 1, 2, 5):  # surge, sway, heave, yaw: both signs, several magnitudes
        assert (w[:, axis] > 0.05).any() and (w[:, axis] < -0.05).any()
        assert np.unique(np.round(np.abs(w[:, axis]), 2)).size > 20
    assert np.abs(w[:, 3:5]).max() == 0.0  # roll and pitch are left to the passive stability
    active = (np.abs(w[:, [0, 1, 2, 5]]) > 1e-9).sum(axis=1)
    assert (active >= 2).mean() > 0.2  # mixtures are common
    assert np.ptp(amplitudes) > 0.1


@pytest.mark.parametrize("profile", PROFILES)
def test_segment_profiles(profile):
    gains = segment_profile(profile, 12, np.random.default_rng(0))
    assert gains.shape == (12,) and gains.min() >= 0.0 and gains.max() == pytest.approx(1.0)
    if profile == "hold":
        assert (gains == 1.0).all()
    elif profile == "pulse":
        assert gains[0] == 1.0 and gains[-1] == 0.0 and set(np.unique(gains)) == {0.0, 1.0}
    else:
        assert np.all(np.diff(gains) > 0) or np.all(np.diff(gains) < 0)


def test_recovery_pushes_away_from_obstacle_in_body_frame():
    cfg = ExplorationConfig()
    # Obstacle to the west of the vehicle (away = east); vehicle faces north: east is body -y (right).
    state = _safe_state(clearance=cfg.min_clearance, away_from_obstacle=np.array([1.0, 0.0]), yaw=math.pi / 2)
    wrench, weight = recovery_wrench(state, cfg)
    assert weight == pytest.approx(1.0)
    np.testing.assert_allclose(wrench[:3], [0.0, -cfg.recovery_strength, 0.0], atol=1e-12)
    assert recovery_wrench(_safe_state(), cfg)[1] == 0.0
    # Halfway into the margin: partial blend.
    half = (cfg.safe_clearance + cfg.min_clearance) / 2
    assert recovery_wrench(_safe_state(clearance=half), cfg)[1] == pytest.approx(0.5)


def test_recovery_from_seabed_surface_and_leash():
    cfg = ExplorationConfig()
    low, weight = recovery_wrench(_safe_state(position=np.array([0.0, 0.0, -4.3])), cfg)
    assert low[2] > 0 and weight > 0.5
    high, _ = recovery_wrench(_safe_state(position=np.array([0.0, 0.0, -0.3])), cfg)
    assert high[2] < 0
    far, weight = recovery_wrench(_safe_state(position=np.array([10.0, 0.0, -2.0])), cfg)
    assert far[0] < 0 and weight == pytest.approx(1.0)  # facing east, home is behind
    policy = ExplorationPolicy(0)
    command = policy.act(_safe_state(position=np.array([0.0, 0.0, -4.4])))
    from aquajepa.sim.vehicle import allocation_matrix

    heave = (allocation_matrix() @ command)[2]
    assert heave > 0  # override makes the vertical thrusters push up


def test_helpers():
    q = [math.cos(0.4), 0.0, 0.0, math.sin(0.4)]
    assert yaw_from_quaternion(q) == pytest.approx(0.8)

    class Ob:
        def __init__(self, kind, x, y, size):
            self.kind, self.x, self.y, self.size = kind, x, y, size

    away = nearest_obstacle_away(np.array([0.0, 0.0, -2.0]), [Ob("cylinder", 2.0, 0.0, (0.3,)),
                                                              Ob("box", 0.0, -5.0, (1.0, 1.0))])
    np.testing.assert_allclose(away, [-1.0, 0.0])
    assert np.array_equal(nearest_obstacle_away(np.zeros(3), []), np.zeros(2))
