"""Benchmark calibration: the three non-learned diagnostic controllers on the factorial scenarios.

Runs ``blind`` (goal displacement only), ``reactive`` (the reactive law, reads the raw sonar and
the DVL) and ``oracle`` (the shared planner whose model is the simulator: exact 0.5 s rollouts
of every candidate and the sonar profile at t+K) on the 120 scenarios of
``factorial_scenarios(5)`` (55 s, the paper's DVL-loss schedule), and prints the calibration
table (success overall / nominal / shifted, by layout and Jerlov level, final error, obstacle
collisions, seabed contacts, CPU seconds per episode) and PASS/FAIL for each pre-registered
criterion of docs/benchmark-calibration.md, judged by ``aquajepa.benchmark.calibration`` (the
one place of the criteria; the report's "Benchmark calibration" section uses it too). No learned
model is involved. Rows (``--json``) carry the closed-loop record's names: ``method``,
``success``, ``final_error``, ``collision`` (obstacle contact), ``seabed_contact``,
``min_clearance``, the scenario factors and ``cpu_s`` (the unit's CPU time per episode).

The camera is 32 x 40 (``--image-size``), rendered only at the reset and for the reactive law
(none of the three reads it, and only reactive the sonar: ``skip_unused_images``, as the study
runner, leaves the episodes unchanged); the sonar fan is the default one (96 beams x 128 bins). Work is split into (controller, chunk)
units run by ``--workers`` spawned processes (one torch thread each); episodes are independent,
so the rows do not depend on the split.

    PYTHONPATH=src .venv/bin/python benchmarks/benchmark_calibration.py \
        [--execution sequence|first] [--layouts open_arc,east_corridor] [--replicates 5] \
        [--controllers blind,reactive,oracle] [--cells nominal,shifted] [--duration 55] [--vehicle paper|t200] \
        [--workers 2] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import resource
import sys
import time

from aquajepa.benchmark.calibration import DIAGNOSTIC_CONTROLLERS as CONTROLLERS
from aquajepa.benchmark.calibration import evaluate_criteria, summarize

VEHICLES = ("paper", "t200")  # BLUEROV2_HEAVY (Stonefish thrusters) or BLUEROV2_HEAVY_T200


def _build(name: str, execution: str, vehicle: str = "paper"):
    from aquajepa.benchmark.diagnostics import BlindController, OracleController
    from aquajepa.control.candidates import PrimitiveBasis
    from aquajepa.control.rollout import ReactiveController
    from aquajepa.sim import BatchedUnderwaterEnv
    from aquajepa.sim.vehicle import BLUEROV2_HEAVY, BLUEROV2_HEAVY_T200

    params = BLUEROV2_HEAVY_T200 if vehicle == "t200" else BLUEROV2_HEAVY
    basis = PrimitiveBasis.from_allocation()  # same thruster geometry for both vehicles

    def plain(scenarios, sensors):
        return BatchedUnderwaterEnv(list(scenarios), sensors, params)

    if name == "blind":
        return BlindController(basis), plain
    if name == "reactive":
        return ReactiveController(basis), plain
    controller = OracleController(basis, execution=execution, params=params)
    return controller, controller.env_factory


def run_unit(name: str, scenario_dicts: list[dict], image_size: tuple[int, int], execution: str,
             vehicle: str = "paper") -> list[dict]:
    """Episodes of one controller on a chunk of scenarios -> one row per episode."""
    import torch

    from aquajepa.benchmark.plan import scenario_factors
    from aquajepa.control.rollout import run_episodes
    from aquajepa.sim import Scenario, SensorConfig

    torch.set_num_threads(1)
    scenarios = [Scenario.from_dict(d) for d in scenario_dicts]
    sensors = SensorConfig(image_height=image_size[0], image_width=image_size[1])
    controller, factory = _build(name, execution, vehicle)
    cpu0 = time.process_time()
    # No diagnostic controller reads the camera and only reactive the sonar: the others' episodes
    # are the same without rendering them between replans (as the study runner runs them).
    results = run_episodes(controller, scenarios, sensors, env_factory=factory, skip_unused_images=True)
    cpu = (time.process_time() - cpu0) / len(scenarios)
    return [{"method": name, "scenario_id": result.scenario.scenario_id, **scenario_factors(result.scenario),
             **{key: result.metrics[key] for key in ("success", "final_error", "collision", "seabed_contact",
                                                     "min_clearance")}, "cpu_s": cpu}
            for result in results]


def _unit(args):
    return run_unit(*args)


def print_report(summary: dict, rows: list[dict], wall: float) -> None:
    keys = ["all", "regime=nominal", "regime=shifted"] + sorted(
        {k for s in summary.values() for k in s if k.startswith(("layout=", "jerlov="))})
    print(f"\n{'controller':<10} {'group':<24} {'success':>9} {'final err m':>11} {'collision':>9} {'seabed':>7}")
    for name, groups in summary.items():
        for key in keys:
            cell = groups.get(key)
            if cell is None:
                continue
            print(f"{name:<10} {key:<24} {cell['successes']:>4}/{cell['episodes']:<4} {cell['final_error']:>11.2f} "
                  f"{cell['collision']:>9.0%} {cell['seabed']:>7.0%}")
        print(f"{name:<10} {'CPU s / episode':<24} {groups['cpu_s_per_episode']:>9.1f}")
    print(f"\n{'criterion':<16} {'rule':<60} {'measured':<40} verdict")
    for check in evaluate_criteria(rows):
        print(f"{check.id:<16} {check.rule:<60} {check.measured:<40} {check.verdict}")
    print(f"\nwall time {wall:.0f} s")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--execution", choices=("sequence", "first"), default="sequence")
    parser.add_argument("--controllers", default=",".join(CONTROLLERS))
    parser.add_argument("--vehicle", choices=VEHICLES, default="paper",
                        help="paper: BLUEROV2_HEAVY (Stonefish thrusters, default); t200: BLUEROV2_HEAVY_T200")
    parser.add_argument("--layouts", default="", help="comma-separated subset of the evaluation layouts")
    parser.add_argument("--cells", default="", help="regimes to keep (nominal, shifted)")
    parser.add_argument("--jerlov", default="", help="Jerlov levels to keep, e.g. 0.10,0.25")
    parser.add_argument("--replicates", type=int, default=5)
    parser.add_argument("--duration", type=float, default=55.0)
    parser.add_argument("--image-size", default="32x40")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--chunk", type=int, default=6, help="scenarios per work unit")
    parser.add_argument("--json", default="", help="write rows and summary here")
    args = parser.parse_args(argv)

    from aquajepa.sim import factorial_scenarios

    names = [c for c in args.controllers.split(",") if c]
    bad = [c for c in names if c not in CONTROLLERS]
    if bad:
        print(f"--controllers: unknown {bad}, choose from {CONTROLLERS}", file=sys.stderr)
        return 2
    h, w = (int(v) for v in args.image_size.lower().split("x"))
    scenarios = factorial_scenarios(args.replicates, duration=args.duration)
    if args.layouts:
        scenarios = [s for s in scenarios if s.layout in args.layouts.split(",")]
    if args.cells:
        scenarios = [s for s in scenarios if s.scenario_id.split("/")[2] in args.cells.split(",")]
    if args.jerlov:
        levels = {round(float(v), 2) for v in args.jerlov.split(",")}
        scenarios = [s for s in scenarios if round(s.jerlov, 2) in levels]
    if not scenarios:
        print("no scenario left after --layouts/--cells/--jerlov", file=sys.stderr)
        return 2
    dicts = [s.to_dict() for s in scenarios]
    # The oracle dominates the cost: its units go first so the workers finish together.
    order = sorted(names, key=lambda n: n != "oracle")
    units = [(name, dicts[i:i + args.chunk], (h, w), args.execution, args.vehicle)
             for name in order for i in range(0, len(dicts), args.chunk)]
    print(f"{len(scenarios)} scenarios x {names}, execution={args.execution}, vehicle={args.vehicle}, {args.duration:.0f} s, "
          f"camera {h}x{w}, {args.workers} workers, {len(units)} units", flush=True)
    start = time.perf_counter()
    rows: list[dict] = []
    if args.workers <= 1:
        for unit in units:
            rows += run_unit(*unit)
    else:
        with mp.get_context("spawn").Pool(args.workers) as pool:
            for chunk_rows in pool.imap_unordered(_unit, units):
                rows += chunk_rows
                print(f"  {chunk_rows[0]['method']}: {len(chunk_rows)} episodes done "
                      f"({time.perf_counter() - start:.0f} s)", flush=True)
    wall = time.perf_counter() - start
    summary = summarize(rows)
    print_report(summary, rows, wall)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    print(f"CPU (workers, user + sys) {children.ru_utime + children.ru_stime:.0f} s; load {os.getloadavg()}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "wall_s": wall, "rows": rows, "summary": summary}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
