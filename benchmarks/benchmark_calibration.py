"""Benchmark calibration: the three non-learned diagnostic controllers on the factorial scenarios.

Runs ``blind`` (goal displacement only), ``reactive`` (the reactive law, reads the raw sonar and
the DVL) and ``oracle`` (the shared planner whose model is the simulator: exact 0.5 s rollouts
of every candidate and the sonar profile at t+K) on the 120 scenarios of
``factorial_scenarios(5)`` (55 s, the paper's DVL-loss schedule), and prints the calibration
table (success overall / nominal / shifted, by layout and Jerlov level, final error, obstacle
collisions, seabed contacts) and PASS/FAIL for each pre-registered criterion of
docs/benchmark-calibration.md. No learned model is involved.

The camera is rendered at 32 x 40 (``--image-size``): none of the three controllers reads it;
the sonar fan is the default one (96 beams x 128 bins). Work is split into (controller, chunk)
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
from collections import defaultdict

import numpy as np

CONTROLLERS = ("blind", "reactive", "oracle")
# Criteria of docs/benchmark-calibration.md (pre-registered).
BLIND_MAX = 0.35
REACTIVE_MAX = 0.60
REACTIVE_SHIFT_RATIO = 0.6
ORACLE_NOMINAL_MIN = 0.95
ORACLE_SHIFTED_MIN = 0.70
# Hull-obstacle distance (m) at or below which a step counts as an obstacle contact when the
# trajectory predates the env's separate contact flags (the BEFORE measurement).
CONTACT_CLEARANCE = 1e-3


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
    results = run_episodes(controller, scenarios, sensors, env_factory=factory)
    cpu = (time.process_time() - cpu0) / len(scenarios)
    rows = []
    for result in results:
        traj, metrics = result.trajectory, result.metrics
        if "obstacle_contact" in traj:
            obstacle = bool(np.any(traj["obstacle_contact"]))
            seabed = bool(np.any(traj["seabed_contact"]))
        else:  # today's trajectories: any contact; an obstacle contact shows as zero clearance
            obstacle = bool(np.min(traj["clearance"]) <= CONTACT_CLEARANCE)
            seabed = bool(np.any(traj["collision"])) and not obstacle
        rows.append({"controller": name, "scenario_id": result.scenario.scenario_id,
                     **scenario_factors(result.scenario), "success": bool(metrics["success"]),
                     "final_error": float(metrics["final_error"]), "obstacle_collision": obstacle,
                     "seabed_contact": seabed, "min_clearance": float(metrics["min_clearance"]),
                     "cpu_s": cpu})
    return rows


def _unit(args):
    return run_unit(*args)


def summarize(rows: list[dict]) -> dict:
    """Per controller: success fractions overall, by regime, layout and Jerlov; mean final error;
    obstacle-collision and seabed-contact rates."""
    by = defaultdict(list)
    for row in rows:
        by[row["controller"]].append(row)
    out = {}
    for name, items in by.items():
        def rate(key, subset):
            return float(np.mean([r[key] for r in subset])) if subset else float("nan")

        def count(subset):
            return f"{sum(r['success'] for r in subset)}/{len(subset)}"

        groups = {"all": items}
        for factor in ("regime", "layout", "jerlov"):
            for level in sorted({r[factor] for r in items}):
                groups[f"{factor}={level}"] = [r for r in items if r[factor] == level]
        out[name] = {key: {"success": rate("success", g), "count": count(g),
                           "final_error": rate("final_error", g),
                           "collision": rate("obstacle_collision", g), "seabed": rate("seabed_contact", g)}
                     for key, g in groups.items()}
        out[name]["cpu_s_per_episode"] = rate("cpu_s", items)
    return out


def criteria(summary: dict) -> list[tuple[str, str, bool | None]]:
    """(id, measured, PASS/FAIL or None when a controller or regime was not run)."""
    def get(name, key):
        return summary.get(name, {}).get(key, {}).get("success")

    checks = []
    blind = get("blind", "all")
    checks.append(("C-blind: blind <= 35 %", f"{blind:.1%}" if blind is not None else "-",
                   None if blind is None else blind <= BLIND_MAX))
    react = get("reactive", "all")
    checks.append(("C-react-all: reactive <= 60 %", f"{react:.1%}" if react is not None else "-",
                   None if react is None else react <= REACTIVE_MAX))
    nom, shi = get("reactive", "regime=nominal"), get("reactive", "regime=shifted")
    ok = None if nom is None or shi is None else shi <= REACTIVE_SHIFT_RATIO * nom
    checks.append(("C-react-shift: reactive shifted <= 0.6 x nominal",
                   f"{shi:.1%} vs 0.6 x {nom:.1%}" if ok is not None else "-", ok))
    onom, oshi = get("oracle", "regime=nominal"), get("oracle", "regime=shifted")
    checks.append(("C-oracle-nom: oracle nominal >= 95 %", f"{onom:.1%}" if onom is not None else "-",
                   None if onom is None else onom >= ORACLE_NOMINAL_MIN))
    checks.append(("C-oracle-shift: oracle shifted >= 70 %", f"{oshi:.1%}" if oshi is not None else "-",
                   None if oshi is None else oshi >= ORACLE_SHIFTED_MIN))
    return checks


def print_report(summary: dict, wall: float) -> None:
    keys = ["all", "regime=nominal", "regime=shifted"] + sorted(
        {k for s in summary.values() for k in s if k.startswith(("layout=", "jerlov="))})
    print(f"\n{'controller':<10} {'group':<24} {'success':>9} {'final err m':>11} {'collision':>9} {'seabed':>7}")
    for name in [c for c in CONTROLLERS if c in summary]:
        for key in keys:
            cell = summary[name].get(key)
            if cell is None:
                continue
            print(f"{name:<10} {key:<24} {cell['count']:>9} {cell['final_error']:>11.2f} "
                  f"{cell['collision']:>9.0%} {cell['seabed']:>7.0%}")
        print(f"{name:<10} {'CPU s / episode':<24} {summary[name]['cpu_s_per_episode']:>9.1f}")
    print("\ncriterion                                          measured                  verdict")
    for label, measured, ok in criteria(summary):
        verdict = "n/a" if ok is None else ("PASS" if ok else "FAIL")
        print(f"{label:<50} {measured:<25} {verdict}")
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
                print(f"  {chunk_rows[0]['controller']}: {len(chunk_rows)} episodes done "
                      f"({time.perf_counter() - start:.0f} s)", flush=True)
    wall = time.perf_counter() - start
    summary = summarize(rows)
    print_report(summary, wall)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    print(f"CPU (workers, user + sys) {children.ru_utime + children.ru_stime:.0f} s; load {os.getloadavg()}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"args": vars(args), "wall_s": wall, "rows": rows, "summary": summary}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
