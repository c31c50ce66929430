"""Wall time of the 720-run ensemble study (6 controllers x 120 scenarios) at given image sizes.

The full 55 s episodes take about ten minutes per size on a 2-core machine, so by default this
runs the real study (all 120 scenarios per lockstep batch, untrained registry models as 3-seed
ensembles, the real runner with shards) at two shortened durations and extrapolates linearly in
the episode duration to 55 s: t(d) = setup + rate x d. Pass ``--durations 55`` to measure it
whole.

    .venv/bin/python benchmarks/closed_loop_wall.py [--sizes 48x64,96x128] [--durations 2,4] [--threads 2]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from aquajepa.evaluation.closed_loop import STUDIES, TRAINING_SEEDS, parse_image_size, run_study
from aquajepa.models.registry import get
from aquajepa.models.world_model import WorldModel
from aquajepa.sim import factorial_scenarios
from aquajepa.sim.scenarios import EVALUATION_DURATION
from aquajepa.train.checkpoint import save_checkpoint


def untrained_models(root: Path, image_size: tuple[int, int]) -> Path:
    for method in STUDIES["ensemble"]:
        if method == "reactive":
            continue
        for seed in TRAINING_SEEDS:
            torch.manual_seed(seed)
            model = WorldModel(get(method), image_size, torch.zeros(15), torch.ones(15), seed=seed)
            save_checkpoint(model, root / method / f"seed{seed}", {"note": "untrained benchmark model"})
    return root


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="48x64,96x128")
    parser.add_argument("--durations", default="2,4", help="shortened episode durations (s)")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--replicates", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    durations = [float(v) for v in args.durations.split(",")]
    scenarios = factorial_scenarios(args.replicates)
    runs = len(STUDIES["ensemble"]) * len(scenarios)
    print(f"ensemble study: {runs} runs, {len(scenarios)} envs per lockstep batch, torch threads {args.threads}")
    for text in args.sizes.split(","):
        size = parse_image_size(text)
        with tempfile.TemporaryDirectory() as tmp:
            models = untrained_models(Path(tmp) / "models", size)
            walls, per_method = [], {}
            for d in durations:
                short = [replace(s, duration=d) for s in scenarios]
                start = time.perf_counter()
                table = run_study(models, "ensemble", Path(tmp) / f"out{d:g}", scenarios=short, image_size=size,
                                  progress=False)
                walls.append(time.perf_counter() - start)
                per_method[d] = (table.groupby("method", sort=False)["wall_time"].sum()).round(1).to_dict()
                print(f"  {text}: episodes of {d:g} s -> {walls[-1]:7.1f} s wall; per controller {per_method[d]}")
        if len(durations) >= 2:
            rate, setup = np.polyfit(durations, walls, 1)
            full = setup + rate * EVALUATION_DURATION
            print(f"{text}: setup {setup:.1f} s + {rate:.2f} s per simulated second -> "
                  f"extrapolated 720-run study at {EVALUATION_DURATION:g} s: {full:.0f} s = {full / 60:.1f} min")
        else:
            print(f"{text}: measured {walls[0]:.0f} s = {walls[0] / 60:.1f} min")


if __name__ == "__main__":
    main()
