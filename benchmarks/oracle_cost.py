"""Oracle cost: CPU seconds per closed-loop episode of the oracle controller, and its decisions.

Runs ``OracleController`` (paper vehicle, execution ``sequence``, default sonar fan, camera
32 x 40 not rendered: the oracle reads no image) on a few factorial scenarios, one episode at a
time in this process (one torch thread), and prints the CPU time of each episode (user + sys of
this process) and their median. It also records every episode's decisions (the chosen candidate
at each replan) and trajectory, so that two versions of the oracle can be checked to decide
identically: ``--json`` writes them, ``--compare`` reads another run's file and reports per
scenario whether the chosen candidates and positions are identical (exit status 1 if not).
Only public APIs are used, so the script measures older code too (``PYTHONPATH=old/src``).

    PYTHONPATH=src .venv/bin/python benchmarks/oracle_cost.py [--scenarios ID,ID] [--duration 55] \
        [--json out.json] [--compare before.json]

The CPU time per episode depends on the machine's load (shared cores run slower): compare
versions in the same session, alternating runs.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

DEFAULT_SCENARIOS = ("open_arc/j0.10/nominal/r0", "open_arc/j0.25/shifted/r2", "east_corridor/j0.20/nominal/r1",
                     "east_corridor/j0.15/shifted/r3", "north_slalom/j0.10/shifted/r0", "north_slalom/j0.20/nominal/r4")


def run(scenario_ids: list[str], duration: float) -> dict[str, dict]:
    """Per scenario: CPU s of its episode, chosen candidates per replan, positions (T+1, 3)."""
    import torch

    from aquajepa.benchmark.diagnostics import OracleController
    from aquajepa.control.candidates import PrimitiveBasis
    from aquajepa.control.rollout import run_episodes
    from aquajepa.sim import SensorConfig, factorial_scenarios

    torch.set_num_threads(1)
    known = {s.scenario_id: s for s in factorial_scenarios(5, duration=duration)}
    unknown = [i for i in scenario_ids if i not in known]
    if unknown:
        raise ValueError(f"--scenarios: unknown factorial id(s) {unknown}")
    basis = PrimitiveBasis.from_allocation()
    sensors = SensorConfig(image_height=32, image_width=40)
    records = {}
    for scenario_id in scenario_ids:
        controller = OracleController(basis)
        start = time.process_time()
        result = run_episodes(controller, [known[scenario_id]], sensors, env_factory=controller.env_factory,
                              skip_unused_images=True)[0]
        cpu = time.process_time() - start
        records[scenario_id] = {"cpu_s": cpu, "success": bool(result.metrics["success"]),
                                "final_error": float(result.metrics["final_error"]),
                                "chosen": result.trajectory["chosen_candidate"].ravel().tolist(),
                                "position": result.trajectory["position"].tolist()}
        print(f"{scenario_id:<34} {cpu:6.2f} CPU-s  final error {records[scenario_id]['final_error']:.3f} m",
              flush=True)
    return records


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", default=",".join(DEFAULT_SCENARIOS), help="factorial scenario ids")
    parser.add_argument("--duration", type=float, default=55.0, help="episode length, s")
    parser.add_argument("--json", default="", help="write per-episode CPU s, decisions and positions here")
    parser.add_argument("--compare", default="", help="a --json file of another run: are the decisions identical?")
    args = parser.parse_args(argv)
    try:
        records = run([s for s in args.scenarios.split(",") if s], args.duration)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    cpu = [r["cpu_s"] for r in records.values()]
    print(f"median {statistics.median(cpu):.2f} CPU-s per {args.duration:.0f} s episode "
          f"(min {min(cpu):.2f}, max {max(cpu):.2f}); load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    if args.json:
        with open(args.json, "w") as handle:
            json.dump(records, handle)
    if args.compare:
        with open(args.compare) as handle:
            other = json.load(handle)
        same = True
        for scenario_id, record in records.items():
            theirs = other.get(scenario_id)
            if theirs is None:
                print(f"{scenario_id}: not in {args.compare}")
                continue
            identical = record["chosen"] == theirs["chosen"] and record["position"] == theirs["position"]
            same &= identical
            print(f"{scenario_id}: decisions and trajectory {'identical' if identical else 'DIFFER'} "
                  f"({theirs['cpu_s']:.2f} -> {record['cpu_s']:.2f} CPU-s)")
        return 0 if same else 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
