"""Pure planner math: cost, targets, ensemble spread, residual, candidate library, planner state."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from aquajepa.control.candidates import (
    AMPLITUDES,
    COMMAND_LIMIT,
    NUM_CANDIDATES,
    PrimitiveBasis,
    build_candidates,
    candidate_names,
)
from aquajepa.control.planner import (
    COST_TERMS,
    NEAR_BINS,
    CostWeights,
    RecedingHorizonPlanner,
    candidate_cost_terms,
    candidate_costs,
    desired_velocity,
    ensemble_std,
    near_range_cost,
    predicted_final_velocity,
    select_sequence,
)
from aquajepa.control.residual import update_residual
from aquajepa.sim.vehicle import allocation_matrix


@pytest.fixture(scope="module")
def basis() -> PrimitiveBasis:
    return PrimitiveBasis.from_allocation()


def test_cost_equals_hand_computation():
    base = torch.tensor([[0.1, 0.0, 0.0]])
    residual = torch.tensor([[0.05, 0.0, 0.0]])
    dv = torch.zeros(2, 1, 2, 3)
    dv[0, 0, 0, 0], dv[1, 0, 0, 0] = 0.1, 0.2  # candidate 0: members disagree by 0.1 m/s on surge
    profile = torch.zeros(2, 1, 2, 32)
    profile[:, :, 0, NEAR_BINS:] = 1.0  # far bins must not count
    profile[0, 0, 0, :NEAR_BINS], profile[1, 0, 0, :NEAR_BINS] = 0.2, 0.4
    candidates = torch.zeros(1, 2, 5, 8)
    candidates[0, 0] = 0.1
    previous = torch.zeros(1, 8)
    target = torch.tensor([[0.4, 0.0, 0.0]])
    final = predicted_final_velocity(base, dv, residual)
    costs = candidate_costs(final, profile, candidates, previous, target)
    # candidate 0: |v - v*|_1 = 0.15 and 0.05 -> 0.10; C_near 0.3 -> 0.015; |u|_1 = 40 x 0.1 = 4 -> 0.004;
    # |u_0 - u_prev|_1 = 0.8 -> 0.004; population std of (0.25, 0.35) = 0.05 -> 0.0025.
    # candidate 1: final velocity 0.15 for both members -> 0.25, everything else 0.
    assert costs.shape == (1, 2)
    assert costs[0, 0].item() == pytest.approx(0.1255, abs=1e-6)
    assert costs[0, 1].item() == pytest.approx(0.25, abs=1e-6)
    best, commands = select_sequence(costs, candidates)
    assert best.tolist() == [0]
    assert torch.equal(commands, candidates[:, 0])  # the whole scored sequence runs
    ramp = candidates.clone()
    ramp[0, 0, 1:] = 0.3
    _, held = select_sequence(costs, ramp, "first")  # the paper's literal reading
    assert torch.equal(held, torch.full((1, 5, 8), 0.1))
    with pytest.raises(ValueError, match="execution"):
        select_sequence(costs, candidates, "last")
    heavy_effort = candidate_costs(final, profile, candidates, previous, target, CostWeights(effort=1.0))
    assert heavy_effort[0, 0].item() == pytest.approx(0.1255 - 0.004 + 4.0, abs=1e-5)


def _cost_before_the_terms(final, profile, candidates, previous, target, weights=CostWeights()):
    """The planner cost as one expression, as it was written before it was split into terms."""
    velocity_error = (final - target[None, :, None, :]).abs().sum(dim=-1)
    cost = (weights.velocity * velocity_error + weights.near * near_range_cost(profile)).mean(dim=0)
    cost = cost + weights.effort * candidates.abs().sum(dim=(-2, -1))
    cost = cost + weights.smoothness * (candidates[:, :, 0, :] - previous[:, None, :]).abs().sum(-1)
    return cost + weights.uncertainty * ensemble_std(final)


@pytest.mark.parametrize("members", [1, 3])
def test_cost_terms_are_the_weighted_terms_and_sum_to_the_cost(basis, members):
    generator = torch.Generator().manual_seed(members)
    batch = 4
    goal = torch.randn(batch, 3, generator=generator) * 3
    previous = torch.rand(batch, 8, generator=generator) * 0.6 - 0.3
    candidates = build_candidates(basis, goal, previous, torch.randn(batch, 3, generator=generator) * 0.2)
    final = torch.randn(members, batch, NUM_CANDIDATES, 3, generator=generator) * 0.3
    profile = torch.rand(members, batch, NUM_CANDIDATES, 32, generator=generator)
    target = desired_velocity(goal)
    weights = CostWeights(velocity=1.3, near=0.07, effort=0.002, smoothness=0.01, uncertainty=0.2)
    terms = candidate_cost_terms(final, profile, candidates, previous, target, weights)
    assert tuple(terms) == COST_TERMS
    assert all(term.shape == (batch, NUM_CANDIDATES) for term in terms.values())
    costs = candidate_costs(final, profile, candidates, previous, target, weights)
    assert torch.equal(costs, terms["velocity"] + terms["near"] + terms["effort"] + terms["smoothness"]
                       + terms["uncertainty"])
    before = _cost_before_the_terms(final, profile, candidates, previous, target, weights)
    if members == 1:
        assert torch.equal(costs, before)  # a single checkpoint: bit for bit
    else:
        torch.testing.assert_close(costs, before, rtol=1e-6, atol=1e-6)  # float rounding of the member mean
    # Each term alone, by its definition (weights included).
    torch.testing.assert_close(terms["near"], weights.near * near_range_cost(profile).mean(dim=0))
    torch.testing.assert_close(terms["effort"], weights.effort * candidates.abs().sum(dim=(-2, -1)))
    torch.testing.assert_close(terms["uncertainty"], weights.uncertainty * ensemble_std(final))
    if members == 1:
        assert torch.equal(terms["uncertainty"], torch.zeros(batch, NUM_CANDIDATES))


def test_cost_terms_of_the_hand_example():
    dv = torch.zeros(2, 1, 2, 3)
    dv[0, 0, 0, 0], dv[1, 0, 0, 0] = 0.1, 0.2
    final = predicted_final_velocity(torch.tensor([[0.1, 0.0, 0.0]]), dv, torch.tensor([[0.05, 0.0, 0.0]]))
    profile = torch.zeros(2, 1, 2, 32)
    profile[0, 0, 0, :NEAR_BINS], profile[1, 0, 0, :NEAR_BINS] = 0.2, 0.4
    candidates = torch.zeros(1, 2, 5, 8)
    candidates[0, 0] = 0.1
    terms = candidate_cost_terms(final, profile, candidates, torch.zeros(1, 8), torch.tensor([[0.4, 0.0, 0.0]]))
    expected = {"velocity": 0.10, "near": 0.015, "effort": 0.004, "smoothness": 0.004, "uncertainty": 0.0025}
    assert {name: round(term[0, 0].item(), 6) for name, term in terms.items()} == expected


def test_plan_result_carries_what_a_trace_needs(basis):
    predictor = BiasedLinearPredictor(bias=0.01, members=3, spread=0.1)
    planner = RecedingHorizonPlanner(predictor, basis)
    goal = torch.tensor([[4.0, 1.0, 0.0], [0.0, -2.0, 0.5]])
    valid = torch.tensor([True, True])
    planner.plan({}, torch.zeros(2, 3), valid, goal)
    velocity = torch.tensor([[0.1, 0.0, 0.0], [0.0, -0.05, 0.0]])
    result = planner.plan({}, velocity, valid, goal)
    assert tuple(result.cost_terms) == COST_TERMS
    assert torch.equal(sum(result.cost_terms.values()), result.costs)
    assert torch.equal(result.target_velocity, desired_velocity(goal))
    assert torch.equal(result.candidates, predictor.calls[-1]["candidates"])
    assert torch.equal(result.predicted_velocity, planner.state.velocity_estimate)
    rows = torch.arange(2)
    chosen_dv = predictor(None, result.candidates, None)["dv"][:, rows, result.best_index].mean(dim=0)
    torch.testing.assert_close(result.predicted_velocity, velocity + chosen_dv + result.residual)
    assert result.residual.abs().sum() > 0  # the second replan adapted it


def test_near_range_cost_uses_nearest_third():
    profile = torch.zeros(32)
    profile[:NEAR_BINS] = 0.6
    assert NEAR_BINS == 11
    assert near_range_cost(profile).item() == pytest.approx(0.6)
    profile[:] = 0.0
    profile[NEAR_BINS:] = 1.0
    assert near_range_cost(profile).item() == 0.0


def test_desired_velocity_caps_the_norm():
    v = desired_velocity(torch.tensor([[3.0, 4.0, 0.0], [0.1, -0.2, 0.05], [0.0, 0.0, 0.0]]))
    assert torch.allclose(v[0], torch.tensor([0.24, 0.32, 0.0]))
    assert torch.allclose(v[1], torch.tensor([0.1, -0.2, 0.05]))
    assert torch.equal(v[2], torch.zeros(3))


def test_ensemble_std_is_population_std_summed_over_axes():
    values = torch.randn(3, 4, 7, 3, generator=torch.Generator().manual_seed(0))
    expected = values.std(dim=0, unbiased=False).sum(dim=-1)
    assert torch.allclose(ensemble_std(values), expected, atol=1e-6)
    assert torch.equal(ensemble_std(values[:1]), torch.zeros(4, 7))


def test_residual_update_blends_clips_and_pauses():
    residual = torch.tensor([[0.04, 0.0, -0.19], [0.1, 0.1, 0.1]])
    observed = torch.tensor([[0.5, 0.1, -2.0], [9.0, 9.0, 9.0]])
    predicted = torch.tensor([[0.3, 0.1, 0.0], [0.0, 0.0, 0.0]])
    out = update_residual(residual, observed, predicted, torch.tensor([True, False]))
    # 0.75 * 0.04 + 0.25 * 0.2 = 0.08; 0; 0.75 * -0.19 + 0.25 * -2 -> clipped to -0.20
    assert torch.allclose(out[0], torch.tensor([0.08, 0.0, -0.20]))
    assert torch.equal(out[1], residual[1])
    with pytest.raises(ValueError, match="alpha"):
        update_residual(residual, observed, predicted, torch.tensor([True, True]), alpha=0.0)


def test_candidate_library_shape_limits_and_structure(basis):
    goal = torch.tensor([[6.0, 3.0, -1.0], [0.0, 0.0, 0.0]])
    previous = torch.tensor([[0.6] * 4 + [-0.1] * 4, [0.0] * 8])
    velocity = torch.tensor([[0.3, -0.1, 0.0], [0.0, 0.0, 0.0]])
    lib = build_candidates(basis, goal, previous, velocity)
    names = candidate_names()
    assert lib.shape == (2, NUM_CANDIDATES, 5, 8) == (2, len(names), 5, 8)
    assert NUM_CANDIDATES == 59
    assert lib.abs().max().item() <= COMMAND_LIMIT + 1e-7
    assert torch.equal(lib[:, names.index("neutral_hold")], torch.zeros(2, 5, 8))
    held = lib[0, names.index("previous_hold")]
    assert torch.allclose(held, previous[0].clamp(-0.45, 0.45).expand(5, 8))
    alloc = torch.as_tensor(allocation_matrix(), dtype=torch.float32)
    # The braking pulse pushes against the velocity for two steps, then stops; zero velocity -> neutral.
    brake = lib[0, names.index("brake_pulse")]
    assert (alloc[:3] @ brake[0]) @ velocity[0] < 0
    assert torch.equal(brake[2:], torch.zeros(3, 8))
    assert torch.equal(lib[1, names.index("brake_pulse")], torch.zeros(5, 8))
    # Axis primitives: peak command equals the amplitude; surge+ produces pure forward force.
    for amp in AMPLITUDES:
        seq = lib[0, names.index(f"surge+_a{amp:.3f}")]
        assert seq.abs().max().item() == pytest.approx(amp, abs=1e-6)
        wrench = alloc @ seq[0]
        assert wrench[0] > 0 and torch.allclose(wrench[1:], torch.zeros(5), atol=1e-6)
    # Goal-aligned translation: the force points at the goal; ramp rises, pulse stops after 2 steps.
    hold = lib[0, names.index("goal_translate_hold_a0.391")]
    force = alloc[:3] @ hold[0]
    cosine = torch.dot(force, goal[0]) / (force.norm() * goal[0].norm())
    assert cosine > 0.95
    ramp = lib[0, names.index("goal_translate_ramp_a0.391")]
    assert torch.allclose(ramp[0] * 5, ramp[4], atol=1e-6)
    pulse = lib[0, names.index("goal_translate_pulse_a0.391")]
    assert torch.equal(pulse[0], hold[0]) and torch.equal(pulse[2:], torch.zeros(3, 8))
    # Turning mixture adds a positive yaw moment for a goal on the left (positive bearing).
    turn = lib[0, names.index("goal_translate_turn_hold_a0.391")]
    assert (alloc[5] @ turn[0]) > (alloc[5] @ hold[0]) + 1e-3
    # A zero goal gives neutral mixtures.
    assert torch.equal(lib[1, names.index("goal_translate_hold_a0.391")], torch.zeros(5, 8))


class BiasedLinearPredictor:
    """dv = gain * surge force of the first command + bias; profile constant. M members differ by spread."""

    image_size = None

    def __init__(self, bias: float = 0.0, members: int = 1, spread: float = 0.0):
        self.bias, self.members, self.spread = bias, members, spread
        self.alloc = torch.as_tensor(allocation_matrix(), dtype=torch.float32)
        self.calls: list[dict] = []

    def __call__(self, inputs, candidates, dt):
        self.calls.append({"inputs": inputs, "candidates": candidates})
        force = candidates[:, :, 0, :] @ self.alloc[:3].T  # (B, C, 3), N per unit
        dv = torch.stack([0.2 * force * (1 + self.spread * m) + self.bias for m in range(self.members)])
        b, c = candidates.shape[:2]
        return {"dv": dv, "sonar_profile": torch.zeros(self.members, b, c, 32)}


def test_planner_matches_brute_force_and_tracks_state(basis):
    predictor = BiasedLinearPredictor(members=3, spread=0.1)
    planner = RecedingHorizonPlanner(predictor, basis)
    goal = torch.tensor([[4.0, 0.0, 0.0], [0.0, -2.0, 0.0]])
    velocity = torch.zeros(2, 3)
    result = planner.plan({}, velocity, torch.tensor([True, True]), goal)
    candidates = predictor.calls[0]["candidates"]
    out = predictor(None, candidates, None)
    costs = candidate_costs(velocity[None, :, None, :] + out["dv"], out["sonar_profile"], candidates,
                            torch.zeros(2, 8), desired_velocity(goal))
    assert torch.equal(result.best_index, costs.argmin(dim=1))
    assert torch.equal(result.commands, candidates[torch.arange(2), costs.argmin(dim=1)])
    assert torch.equal(planner.state.previous_command, result.commands[:, -1])  # last executed command
    # surge goal -> positive surge force; starboard goal -> negative sway force
    alloc = torch.as_tensor(allocation_matrix(), dtype=torch.float32)
    assert (alloc @ result.commands[0, 0])[0] > 0 and (alloc @ result.commands[1, 0])[1] < 0


def test_residual_learns_bias_only_while_dvl_valid(basis):
    bias = 0.08  # the model under-predicts: true dv = predicted + bias
    predictor = BiasedLinearPredictor()
    planner = RecedingHorizonPlanner(predictor, basis)
    goal = torch.tensor([[0.0, 0.0, 0.0]])
    valid, lost = torch.tensor([True]), torch.tensor([False])
    truth = torch.zeros(1, 3)
    for _ in range(30):
        planner.plan({}, truth, valid, goal)
        truth = planner.state.pending_model_velocity + bias  # the world: model + constant bias
    assert torch.allclose(planner.state.residual, torch.full((1, 3), bias), atol=1e-3)
    frozen = planner.state.residual.clone()
    estimate = planner.state.velocity_estimate.clone()
    result = planner.plan({}, torch.full((1, 3), 5.0), lost, goal)  # garbage DVL while lost: ignored
    assert torch.equal(planner.state.residual, frozen)
    assert torch.equal(result.base_velocity, estimate)
    # first valid reading after a loss window: prediction had no valid base -> still paused
    planner.plan({}, torch.full((1, 3), 5.0), valid, goal)
    assert torch.equal(planner.state.residual, frozen)
    planner.plan({}, planner.state.pending_model_velocity + bias, valid, goal)
    assert torch.allclose(planner.state.residual, frozen, atol=1e-4)  # already converged: stays


def test_residual_disabled_for_oracles(basis):
    planner = RecedingHorizonPlanner(BiasedLinearPredictor(), basis, use_residual=False)
    goal = torch.zeros(1, 3)
    for _ in range(3):
        planner.plan({}, torch.full((1, 3), 0.3), torch.tensor([True]), goal)
    assert torch.equal(planner.state.residual, torch.zeros(1, 3))


def test_basis_rejects_bad_allocation():
    with pytest.raises(ValueError, match="wrench_to_command"):
        PrimitiveBasis.from_allocation(lambda w: np.zeros((6, 4)))
    with pytest.raises(ValueError, match="all-zero"):
        PrimitiveBasis.from_allocation(lambda w: np.zeros((6, 8)))
