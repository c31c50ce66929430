"""What runs between replans: the chosen sequence or its first command held (issue 14, item 1).

Drives the same factorial scenarios with each learned planner (and the simulator oracle) twice,
once per ``execution`` of :class:`~aquajepa.control.planner.RecedingHorizonPlanner`:

- ``first``: the paper's text, "the first thruster vector of the minimum-cost sequence is held
  until the next 2 Hz update" (the scored sequence never runs; the residual compares the
  prediction of the scored sequence with the outcome of the held command);
- ``sequence``: the chosen K = 5 commands run over the 0.5 s to the next replan.

and prints per controller and execution: successes, mean final error, command total variation,
the share of replans that chose a ramp, and the mean |surge residual| (m/s; 0.20 is its clip).
Pairing is by construction (same scenarios, same worlds). Learned checkpoints come from
``--models DIR`` (``DIR/<method>/seed<S>``, e.g. ``RUN/models`` of ``aquajepa reproduce``)::

    python benchmarks/planner_execution.py --models runs/x/models --methods aquajepa_robust,aquajepa_base \
        --seeds 11 [--replicates 1] [--oracle] [--duration 55] [--executions sequence] [--trace DIR]

Any registered method runs (``state_only_nodrop`` too, which no study holds). ``--trace DIR``
writes the learned planners' per-replan traces (``aquajepa.benchmark.trace``) into
``DIR/<execution>/<method>/seed-1/``, for ``benchmarks/trace_summary.py DIR/<execution>``.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from aquajepa.benchmark.diagnostics import OracleController
from aquajepa.benchmark.studies import ENSEMBLE_SEED, ControllerSpec
from aquajepa.benchmark.trace import trace_store, write_traces
from aquajepa.control.candidates import PrimitiveBasis, candidate_names
from aquajepa.control.planner import EXECUTIONS, EnsemblePredictor
from aquajepa.control.rollout import PlannerController, load_checked_model, run_episodes
from aquajepa.parsing import parse_seeds
from aquajepa.sim import SensorConfig, factorial_scenarios

RAMPS = np.array(["_ramp_" in name for name in candidate_names()])


class TracingController:
    """Wraps a planner controller and keeps the residual after every replan (for the table)."""

    def __init__(self, inner: PlannerController) -> None:
        self.inner = inner
        self.needs_images = inner.needs_images
        self.residuals: list[np.ndarray] = []

    def reset(self, batch: int) -> None:
        self.inner.reset(batch)

    def act(self, obs, goal_body, dvl_valid):
        out = self.inner.act(obs, goal_body, dvl_valid)
        self.residuals.append(self.inner.planner.state.residual.numpy().copy())
        return out


def summarize(label: str, execution: str, results, residuals: list[np.ndarray], seconds: float) -> str:
    chosen = np.stack([r.trajectory["chosen_candidate"] for r in results])
    ramps = RAMPS[chosen[chosen >= 0]].mean() if (chosen >= 0).any() else float("nan")
    surge = np.abs(np.stack(residuals)[:, :, 0]).mean() if residuals else 0.0
    m = [r.metrics for r in results]
    return (f"| {label} | {execution} | {sum(x['success'] for x in m)}/{len(m)} "
            f"| {np.mean([x['final_error'] for x in m]):.2f} | {np.mean([x['command_tv'] for x in m]):.1f} "
            f"| {ramps:.2f} | {surge:.3f} | {seconds:.0f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", type=Path, help="directory with <method>/seed<S>/ checkpoints")
    parser.add_argument("--methods", default="", help="comma-separated learned methods")
    parser.add_argument("--seeds", default="11", help="ensemble members (training seeds)")
    parser.add_argument("--replicates", type=int, default=1)
    parser.add_argument("--duration", type=float, default=55.0, help="episode length (s)")
    parser.add_argument("--oracle", action="store_true", help="also the simulator oracle (slow)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--executions", default=",".join(EXECUTIONS), help="comma-separated, of sequence, first")
    parser.add_argument("--trace", type=Path, help="write the learned planners' per-replan traces here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    scenarios = [replace(s, duration=args.duration) for s in factorial_scenarios(args.replicates)]
    basis = PrimitiveBasis.from_allocation()
    seeds = parse_seeds(args.seeds)
    controllers = []
    size = (48, 64)  # the oracle's; learned planners render what their models were trained on
    for method in [m for m in args.methods.split(",") if m]:
        members = [load_checked_model(args.models / method / f"seed{s}", method) for s in seeds]
        predictor = EnsemblePredictor(members)
        size = predictor.image_size
        controllers.append((method, lambda execution, p=predictor: (
            PlannerController(p, basis, execution=execution, trace=args.trace is not None), None)))
    if args.oracle:
        def oracle(execution):
            controller = OracleController(basis, execution=execution)
            if args.trace is not None:
                controller.trace_records = []  # the oracle is a PlannerController: trace it too
            return controller, controller.env_factory
        controllers.append(("oracle", oracle))
    sensors = SensorConfig(image_height=size[0], image_width=size[1])
    print(f"{len(scenarios)} scenarios x {args.duration:g} s, images {size[0]}x{size[1]}, members {seeds}")
    print("| controller | execution | success | final error m | command TV | ramp share | mean abs surge residual m/s | wall s |")
    print("|---|---|---|---|---|---|---|---|")
    executions = [e for e in args.executions.split(",") if e]
    unknown = sorted(set(executions) - set(EXECUTIONS))
    if unknown:
        raise SystemExit(f"error: --executions: unknown {unknown}; choose from {', '.join(EXECUTIONS)}")
    for label, make in controllers:
        for execution in executions:
            controller, env_factory = make(execution)
            traced = TracingController(controller)
            start = time.perf_counter()
            results = run_episodes(traced, scenarios, sensors, env_factory=env_factory, skip_unused_images=True)
            print(summarize(label, execution, results, traced.residuals, time.perf_counter() - start), flush=True)
            if controller.trace_records is not None:
                write_traces(trace_store(args.trace / execution), ControllerSpec(label, ENSEMBLE_SEED),
                             controller.trace_records, results)


if __name__ == "__main__":
    main()
