"""How strongly each learned model thinks the axis primitives act, against the simulator (issue 14).

A per-replan trace shows only the chosen candidate, whose prediction the next DVL reading checks;
what the planner did not choose is never checked. This drives each learned planner (a seed
ensemble) through a few factorial scenarios and, at every replan, also rolls every candidate out
exactly in a copy of the live world (``aquajepa.benchmark.diagnostics.OraclePredictor``), then
prints per model the mean 0.5 s response of the strongest axis primitives relative to the
neutral hold, on their own axis (m/s), predicted / true, and the mean absolute error of the
predicted velocity change over all candidates per axis::

    python benchmarks/candidate_response.py --models RUN/models --methods supervised,aquajepa_base \
        --seeds 11,22 [--scenarios open_arc/j0.15/nominal/r0,...] [--threads 1]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from aquajepa.benchmark.diagnostics import OraclePredictor, oracle_env_factory
from aquajepa.control.candidates import PrimitiveBasis, candidate_names
from aquajepa.control.planner import EnsemblePredictor
from aquajepa.control.rollout import PlannerController, load_checked_model, run_episodes
from aquajepa.parsing import parse_seeds
from aquajepa.sim import SensorConfig, factorial_scenarios

SCENARIOS = "open_arc/j0.15/nominal/r0,east_corridor/j0.20/nominal/r0,north_slalom/j0.25/nominal/r0"
PRIMITIVES = (("heave-_a0.345", 2), ("heave+_a0.345", 2), ("surge+_a0.345", 0), ("sway+_a0.345", 1))


class ScoredAgainstTheSimulator:
    """A predictor that returns the model's scores and keeps them with the exact ones."""

    def __init__(self, model: EnsemblePredictor, oracle: OraclePredictor) -> None:
        self.model, self.oracle = model, oracle
        self.image_size, self.horizon = model.image_size, model.horizon
        self.predicted: list[np.ndarray] = []
        self.true: list[np.ndarray] = []

    def __call__(self, inputs, candidates, dt):
        out = self.model(inputs, candidates, dt)
        self.predicted.append(out["dv"].mean(dim=0).numpy())
        self.true.append(self.oracle(inputs, candidates, dt)["dv"][0].numpy())
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", type=Path, required=True, help="directory with <method>/seed<S>/ checkpoints")
    parser.add_argument("--methods", required=True, help="comma-separated learned methods")
    parser.add_argument("--seeds", default="11", help="ensemble members (training seeds)")
    parser.add_argument("--scenarios", default=SCENARIOS, help="comma-separated factorial scenario ids")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    wanted = args.scenarios.split(",")
    scenarios = [s for s in factorial_scenarios(1 + max(int(w.rsplit("/r", 1)[1]) for w in wanted))
                 if s.scenario_id in wanted]
    names = candidate_names()
    neutral = names.index("neutral_hold")
    basis = PrimitiveBasis.from_allocation()
    print("| method | " + " | ".join(f"{n} predicted / true" for n, _ in PRIMITIVES) + " | dv MAE x, y, z |")
    print("|---|" + "---|" * (len(PRIMITIVES) + 1))
    for method in [m for m in args.methods.split(",") if m]:
        model = EnsemblePredictor([load_checked_model(args.models / method / f"seed{s}", method)
                                   for s in parse_seeds(args.seeds)])
        oracle = OraclePredictor(sonar=False)
        scored = ScoredAgainstTheSimulator(model, oracle)
        size = model.image_size
        assert size is not None
        run_episodes(PlannerController(scored, basis), scenarios,
                     SensorConfig(image_height=size[0], image_width=size[1]), env_factory=oracle_env_factory(oracle))
        predicted, true = np.concatenate(scored.predicted), np.concatenate(scored.true)  # (replans x B, C, 3)
        cells = []
        for name, axis in PRIMITIVES:
            index = names.index(name)
            cells.append(f"{np.mean(predicted[:, index, axis] - predicted[:, neutral, axis]):+.3f} / "
                         f"{np.mean(true[:, index, axis] - true[:, neutral, axis]):+.3f}")
        error = np.abs(predicted - true).mean(axis=(0, 1))
        print(f"| {method} | " + " | ".join(cells) + f" | {error[0]:.3f}, {error[1]:.3f}, {error[2]:.3f} |",
              flush=True)


if __name__ == "__main__":
    main()
