"""The shared receding-horizon planner (SPEC section 6).

The math is a set of pure batched functions (no environment, I/O or logging):
:func:`desired_velocity`, :func:`predicted_final_velocity`, :func:`near_range_cost`,
:func:`ensemble_std`, :func:`candidate_cost_terms` (summed by :func:`candidate_costs`) and
:func:`select_sequence`.
:class:`RecedingHorizonPlanner` strings them together with the per-environment state that a
2 Hz loop needs (previous command, residual, velocity estimate) around a :class:`Predictor`.

Execution (a deviation from the paper's text, docs/planner.md "What runs between replans"): the
whole chosen K = 5 sequence runs over the 0.5 s to the next replan (K commands at 10 Hz span
exactly one replan interval), so the sequence that was scored is the sequence that runs and the
residual compares a prediction with the outcome of what was executed. ``execution="first"``
keeps the paper's literal reading (the first command held for 0.5 s) for comparison.

Cost of candidate ``u`` (B envs x C candidates, averaged over M ensemble members)::

    J(u) = 1.0 mean_m |v_m - v*|_1 + 0.05 mean_m C_near,m + 0.001 |u|_1 + 0.005 |u_0 - u_prev|_1
           + 0.05 sum_axes Std_m[v_m]

with ``v_m = v_base + dv_m + residual``; ``|u|_1`` over the whole K x 8 sequence.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol, runtime_checkable

import torch

from aquajepa.control.candidates import PrimitiveBasis, build_candidates
from aquajepa.control.residual import RESIDUAL_ALPHA, RESIDUAL_CLIP, update_residual
from aquajepa.facts import CONTROL_DT, HORIZON, SONAR_PROFILE_BINS

VELOCITY_CAP = 0.40  # m/s, on the norm of v*
NEAR_BINS = -(-SONAR_PROFILE_BINS // 3)  # nearest third of 32 bins, rounded up: 11


@dataclass(frozen=True)
class CostWeights:
    """Weights of the planner cost J (dimensionless multipliers of m/s, profile and command units)."""

    velocity: float = 1.0
    near: float = 0.05
    effort: float = 0.001
    smoothness: float = 0.005
    uncertainty: float = 0.05


@runtime_checkable
class Predictor(Protocol):
    """Anything that scores candidate sequences: one model, an ensemble or an oracle.

    ``__call__(inputs, candidates (B, C, K, 8), dt (B, 1) s)`` returns ``{"dv": (M, B, C, 3),
    "sonar_profile": (M, B, C, 32)}`` for M ensemble members (M = 1 for a single model).
    ``image_size`` is the (H, W) its image inputs must have (None if it takes no images). An
    optional ``horizon`` attribute (K it was trained with) must equal the planner's horizon.
    """

    image_size: tuple[int, int] | None

    def __call__(self, inputs: dict[str, torch.Tensor], candidates: torch.Tensor,
                 dt: torch.Tensor) -> dict[str, torch.Tensor]: ...


class EnsemblePredictor:
    """Stack ``predict_candidates`` of one or more world models into the (M, ...) layout.

    Members must share an image size and training horizon (they are seeds of one method).
    """

    def __init__(self, models: Sequence[Any]) -> None:
        if not models:
            raise ValueError("an ensemble needs at least one model")
        sizes = {tuple(m.image_size) for m in models}
        if len(sizes) != 1:
            raise ValueError(f"ensemble members have different image sizes: {sorted(sizes)}")
        horizons = {getattr(m, "horizon", None) for m in models}
        if len(horizons) != 1:
            raise ValueError(f"ensemble members were trained with different horizons: {sorted(horizons, key=str)}")
        self.models = list(models)
        self.image_size: tuple[int, int] | None = sizes.pop()
        self.horizon: int | None = horizons.pop()

    @property
    def needs_images(self) -> bool:
        """Whether any member reads camera or sonar (a state-only ensemble does not)."""
        return any(m.config.use_camera or m.config.use_sonar for m in self.models)

    def __call__(self, inputs: dict[str, torch.Tensor], candidates: torch.Tensor,
                 dt: torch.Tensor) -> dict[str, torch.Tensor]:
        with torch.inference_mode():
            outputs = [m.predict_candidates(inputs, candidates, dt) for m in self.models]
        return _stack_members(outputs)

    def score_latents(self, latents: torch.Tensor, candidates: torch.Tensor, dt: torch.Tensor) -> dict[str, torch.Tensor]:
        """The same layout from already encoded observations: latents (M, B, 64), one row per member
        (``WorldModel.score_candidates``; what the ONNX export traces)."""
        return _stack_members([m.score_candidates(z, candidates, dt) for m, z in zip(self.models, latents, strict=True)])


def _stack_members(outputs: Sequence[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    """Members' {"dv": (B, C, 3), "sonar_profile": (B, C, 32)} -> the (M, B, C, ...) float32 layout."""
    return {key: torch.stack([o[key].float() for o in outputs]) for key in ("dv", "sonar_profile")}


def desired_velocity(goal_body: torch.Tensor, cap: float = VELOCITY_CAP) -> torch.Tensor:
    """v*: the body-frame goal displacement (m, read as m/s with unit gain) with its norm capped.

    (B, 3) -> (B, 3) m/s; ``|v*| = min(|d|, cap)``, direction unchanged.
    """
    norm = torch.linalg.vector_norm(goal_body, dim=-1, keepdim=True)
    return goal_body * torch.clamp(cap / norm.clamp_min(1e-9), max=1.0)


def predicted_final_velocity(base_velocity: torch.Tensor, dv: torch.Tensor,
                             residual: torch.Tensor) -> torch.Tensor:
    """v_hat_{t+K} = v_base + dv + residual: (B, 3), (M, B, C, 3), (B, 3) -> (M, B, C, 3) m/s."""
    return dv + (base_velocity + residual)[None, :, None, :]


def near_range_cost(profile: torch.Tensor, near_bins: int = NEAR_BINS) -> torch.Tensor:
    """C_near: mean of the nearest ``near_bins`` range bins (bin 0 = nearest) of (..., P) -> (...)."""
    return profile[..., :near_bins].mean(dim=-1)


def ensemble_std(values: torch.Tensor) -> torch.Tensor:
    """Population std over the leading member axis, summed over the last axis: (M, ..., D) -> (...).

    Written out explicitly: ``torch.var`` over a tiny leading axis is ~100x slower on CPU.
    M = 1 gives 0.
    """
    members = values.shape[0]
    mean = values.sum(dim=0) / members
    centered = values - mean
    variance = (centered * centered).sum(dim=0) / members
    return variance.sqrt().sum(dim=-1)


COST_TERMS = ("velocity", "near", "effort", "smoothness", "uncertainty")  # the weighted terms of J, in order


def candidate_cost_terms(final_velocity: torch.Tensor, sonar_profile: torch.Tensor, candidates: torch.Tensor,
                         previous_command: torch.Tensor, target_velocity: torch.Tensor,
                         weights: CostWeights = CostWeights()) -> dict[str, torch.Tensor]:
    """The weighted terms of the planner cost J for every candidate, each (B, C), keys ``COST_TERMS``.

    Args:
        final_velocity: (M, B, C, 3) predicted body velocity at t+K (m/s) per member.
        sonar_profile: (M, B, C, 32) predicted sonar range-intensity profile in [0, 1].
        candidates: (B, C, K, 8) command sequences.
        previous_command: (B, 8) last executed command.
        target_velocity: (B, 3) v* (m/s).
        weights: the cost weights.

    Returns:
        velocity (member mean of the weighted |v_m - v*|_1), near (member mean of the weighted
        C_near), effort, smoothness and uncertainty, already multiplied by their weights.
    """
    velocity_error = (final_velocity - target_velocity[None, :, None, :]).abs().sum(dim=-1)
    return {
        "velocity": (weights.velocity * velocity_error).mean(dim=0),
        "near": (weights.near * near_range_cost(sonar_profile)).mean(dim=0),
        "effort": weights.effort * candidates.abs().sum(dim=(-2, -1)),
        "smoothness": weights.smoothness * (candidates[:, :, 0, :] - previous_command[:, None, :]).abs().sum(-1),
        "uncertainty": weights.uncertainty * ensemble_std(final_velocity),
    }


def candidate_costs(final_velocity: torch.Tensor, sonar_profile: torch.Tensor, candidates: torch.Tensor,
                    previous_command: torch.Tensor, target_velocity: torch.Tensor,
                    weights: CostWeights = CostWeights()) -> torch.Tensor:
    """Planner cost J (B, C) for every candidate, lower is better: the sum of
    :func:`candidate_cost_terms` (same arguments), in ``COST_TERMS`` order."""
    return sum_cost_terms(candidate_cost_terms(final_velocity, sonar_profile, candidates, previous_command,
                                               target_velocity, weights))


def sum_cost_terms(terms: dict[str, torch.Tensor]) -> torch.Tensor:
    """J (B, C) from :func:`candidate_cost_terms`' terms, summed in ``COST_TERMS`` order."""
    cost = terms[COST_TERMS[0]]
    for name in COST_TERMS[1:]:
        cost = cost + terms[name]
    return cost


EXECUTIONS = ("sequence", "first")


def select_sequence(costs: torch.Tensor, candidates: torch.Tensor,
                    execution: str = "sequence") -> tuple[torch.Tensor, torch.Tensor]:
    """Argmin per environment and the K commands to run until the next replan.

    (B, C) costs, (B, C, K, 8) candidates -> best index (B,), commands (B, K, 8) in [-1, 1].
    ``execution="sequence"`` returns the chosen candidate itself; ``"first"`` its first command
    repeated K times (the paper's "first thruster vector is held").
    """
    if execution not in EXECUTIONS:
        raise ValueError(f"execution must be one of {EXECUTIONS}, got {execution!r}")
    best = costs.argmin(dim=1)
    chosen = candidates[torch.arange(costs.shape[0]), best]
    if execution == "first":
        chosen = chosen[:, :1].expand_as(chosen).clone()
    return best, chosen


@dataclass
class PlannerState:
    """Per-environment memory between replans (all tensors with leading B).

    ``velocity_estimate`` is the planner's prediction of the body velocity at the next replan
    (the residual-corrected ensemble-mean v_hat of the executed candidate); it is the base
    velocity when the DVL is invalid. ``pending_model_velocity`` is the same prediction without
    the residual, compared with the next valid DVL reading by the residual update.
    """

    previous_command: torch.Tensor  # (B, 8)
    residual: torch.Tensor  # (B, 3)
    velocity_estimate: torch.Tensor  # (B, 3)
    pending_model_velocity: torch.Tensor  # (B, 3)
    pending_from_valid: torch.Tensor  # (B,) bool: that prediction started from a valid DVL reading

    @classmethod
    def initial(cls, batch: int) -> PlannerState:
        """At rest with no residual and no pending prediction."""
        zeros3 = torch.zeros(batch, 3)
        return cls(torch.zeros(batch, 8), zeros3.clone(), zeros3.clone(), zeros3.clone(),
                   torch.zeros(batch, dtype=torch.bool))


@dataclass
class PlanResult:
    """What one replan decided: the commands to run over the next K steps (B, K, 8), best index
    (B,), costs (B, C), base velocity (B, 3) m/s and the residual used (B, 3) m/s; for traces,
    the weighted cost terms (``COST_TERMS``, each (B, C)), v* (B, 3) m/s, the chosen candidate's
    residual-corrected ensemble-mean v_hat at the next replan (B, 3) m/s and the scored library
    (B, C, K, 8). All are the tensors the replan computed anyway (no copies)."""

    commands: torch.Tensor
    best_index: torch.Tensor
    costs: torch.Tensor
    base_velocity: torch.Tensor
    residual: torch.Tensor
    cost_terms: dict[str, torch.Tensor] = field(default_factory=dict)
    target_velocity: torch.Tensor | None = None
    predicted_velocity: torch.Tensor | None = None
    candidates: torch.Tensor | None = None


@dataclass
class LibraryScores:
    """The scored library of one replan: candidates (B, C, K, 8), the members' predicted dv
    (M, B, C, 3) m/s and sonar profiles (M, B, C, 32), the costs (B, C), their weighted terms
    (name -> (B, C), :func:`candidate_cost_terms`) and v* (B, 3) m/s."""

    candidates: torch.Tensor
    dv: torch.Tensor
    sonar_profile: torch.Tensor
    costs: torch.Tensor
    terms: dict[str, torch.Tensor]
    target_velocity: torch.Tensor


@dataclass
class RecedingHorizonPlanner:
    """The shared planner around a :class:`Predictor`, with its 2 Hz state for B environments.

    ``use_residual=False`` disables the residual correction (e.g. for an oracle). ``execution``:
    see :func:`select_sequence`.
    """

    predictor: Predictor
    basis: PrimitiveBasis
    weights: CostWeights = field(default_factory=CostWeights)
    horizon: int = HORIZON
    dt: float = HORIZON * CONTROL_DT
    use_residual: bool = True
    alpha: float = RESIDUAL_ALPHA
    residual_clip: float = RESIDUAL_CLIP
    execution: str = "sequence"
    state: PlannerState | None = None

    def __post_init__(self) -> None:
        trained = getattr(self.predictor, "horizon", None)  # None: no training horizon (an oracle)
        if trained is not None and trained != self.horizon:
            raise ValueError(f"the predictor was trained with horizon {trained}, but the planner's candidate "
                             f"library has horizon {self.horizon}")
        if self.execution not in EXECUTIONS:
            raise ValueError(f"execution must be one of {EXECUTIONS}, got {self.execution!r}")

    def reset(self, batch: int) -> None:
        """Forget everything: B environments at rest."""
        self.state = PlannerState.initial(batch)

    def score_library(self, predict: Callable[[torch.Tensor, torch.Tensor], dict[str, torch.Tensor]],
                      goal_body: torch.Tensor, previous_command: torch.Tensor, base_velocity: torch.Tensor,
                      residual: torch.Tensor) -> LibraryScores:
        """The stateless core of a replan: build the library, predict every candidate, cost it.

        ``predict(candidates (B, C, K, 8), dt (B, 1) s)`` returns the :class:`Predictor` layout
        (``dv`` (M, B, C, 3), ``sonar_profile`` (M, B, C, 32)). goal_body (B, 3) m, previous_command
        (B, 8), base_velocity (B, 3) m/s and residual (B, 3) m/s as in :meth:`plan`. The ONNX
        export (``control.export``) traces this very method, so the exported planner follows it.
        """
        candidates = build_candidates(self.basis, goal_body, previous_command, base_velocity, self.horizon)
        prediction = predict(candidates, torch.full((goal_body.shape[0], 1), self.dt))
        dv, profile = prediction["dv"].float(), prediction["sonar_profile"].float()
        final_velocity = predicted_final_velocity(base_velocity, dv, residual)
        target = desired_velocity(goal_body)
        terms = candidate_cost_terms(final_velocity, profile, candidates, previous_command, target, self.weights)
        return LibraryScores(candidates, dv, profile, sum_cost_terms(terms), terms, target)

    def plan(self, inputs: dict[str, torch.Tensor], dvl_velocity: torch.Tensor, dvl_valid: torch.Tensor,
             goal_body: torch.Tensor) -> PlanResult:
        """One replan.

        Args:
            inputs: model inputs (from ``observation_to_tensors``) for the B environments; DVL
                velocity and altitude must already be zeroed where the DVL is invalid.
            dvl_velocity: (B, 3) DVL body velocity (m/s); ignored where invalid.
            dvl_valid: (B,) bool DVL lock (the planner's velocity-valid flag).
            goal_body: (B, 3) goal displacement in the DVL body frame (m).

        Returns:
            the :class:`PlanResult`; ``result.commands[:, k]`` runs at step k after the replan,
            k = 0 .. K-1 (K = ``REPLAN_EVERY``).
        """
        state = self.state
        if state is None:
            state = PlannerState.initial(goal_body.shape[0])
        valid = dvl_valid.to(torch.bool)
        dvl_velocity = dvl_velocity.to(torch.float32)
        residual = state.residual
        if self.use_residual:
            residual = update_residual(residual, dvl_velocity, state.pending_model_velocity,
                                       valid & state.pending_from_valid, self.alpha, self.residual_clip)
        base = torch.where(valid[:, None], dvl_velocity, state.velocity_estimate)
        scores = self.score_library(lambda candidates, dt: self.predictor(inputs, candidates, dt), goal_body,
                                    state.previous_command, base, residual)
        candidates, dv, costs, terms, target = (scores.candidates, scores.dv, scores.costs, scores.terms,
                                                scores.target_velocity)
        best, commands = select_sequence(costs, candidates, self.execution)
        rows = torch.arange(best.shape[0])
        # The chosen candidate's prediction: with execution="sequence" it is the prediction of what
        # runs, which the residual then compares with the DVL at the next replan.
        chosen_dv = dv[:, rows, best, :].mean(dim=0)
        predicted = base + chosen_dv + residual
        self.state = replace(state, previous_command=commands[:, -1], residual=residual,
                             velocity_estimate=predicted,
                             pending_model_velocity=base + chosen_dv, pending_from_valid=valid)
        return PlanResult(commands, best, costs, base, residual, terms, target, predicted, candidates)
