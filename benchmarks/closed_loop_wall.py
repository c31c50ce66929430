"""Wall time of the 720-run ensemble study (6 controllers x 120 scenarios) at given image sizes.

Runs the real study (all 120 scenarios per lockstep batch, untrained registry models as 3-seed
ensembles, the real runner writing shards) for two configurations in the same process:

- ``previous``: one process with ``--threads`` torch threads, the action GRU run as ``nn.GRU``
  over every (environment, candidate) row, camera and sonar rendered for every controller (the
  runner before the speed-ups);
- ``new``: ``--workers`` spawned processes with one torch thread each, the unrolled GRU over the
  distinct candidate columns, no rendering for the image-free state-only ensemble.

A full 55 s study takes several minutes per size and configuration on a 2-core machine, so by
default the episodes are shortened to ``--durations`` and the wall time is extrapolated linearly
in the episode duration to 55 s: t(d) = setup + rate x d (said so in the output). Pass
``--durations 55 --configs new`` to measure the real study whole.

    flock /tmp/aquajepa-bench.lock .venv/bin/python benchmarks/closed_loop_wall.py \
        [--sizes 48x64,96x128] [--durations 2,4] [--configs previous,new] [--threads 2] [--workers 2]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import resource
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from aquajepa.benchmark.runner import run_study
from aquajepa.benchmark.studies import STUDIES
from aquajepa.control import rollout
from aquajepa.facts import TRAINING_SEEDS
from aquajepa.models import world_model
from aquajepa.models.registry import get
from aquajepa.models.world_model import WorldModel
from aquajepa.parsing import parse_image_size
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


def legacy_action_summary(gru, candidates):
    """The previous inference path: ``nn.GRU`` over all B x C rows."""
    batch, count, steps, width = candidates.shape
    return gru(candidates.reshape(batch * count, steps, width))[1][-1].reshape(batch, count, -1)


@contextlib.contextmanager
def previous_configuration():
    """Patch this (serial) process back to the runner's previous inference and rendering."""
    saved = world_model.candidate_action_summary, rollout.PlannerController.needs_images
    world_model.candidate_action_summary = legacy_action_summary
    rollout.PlannerController.needs_images = True
    try:
        yield
    finally:
        world_model.candidate_action_summary, rollout.PlannerController.needs_images = saved


def cpu_seconds() -> float:
    """CPU time of this process and its reaped children (the spawned workers), s."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def timed_study(config: str, models: Path, out: Path, scenarios, size, threads: int,
                workers: int) -> tuple[float, float]:
    """(wall, CPU) seconds of one study run."""
    start, cpu = time.perf_counter(), cpu_seconds()
    if config == "previous":
        torch.set_num_threads(threads)
        with previous_configuration():
            run_study(models, "ensemble", out, scenarios=scenarios, image_size=size, progress=False)
    else:
        run_study(models, "ensemble", out, scenarios=scenarios, image_size=size, progress=False,
                  workers=workers, torch_threads=1)
    return time.perf_counter() - start, cpu_seconds() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="48x64,96x128")
    parser.add_argument("--durations", default="2,4", help="shortened episode durations (s)")
    parser.add_argument("--configs", default="previous,new")
    parser.add_argument("--threads", type=int, default=2, help="torch threads of the previous (serial) runner")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--replicates", type=int, default=5)
    args = parser.parse_args()
    durations = [float(v) for v in args.durations.split(",")]
    configs = args.configs.split(",")
    scenarios = factorial_scenarios(args.replicates)
    runs = len(STUDIES["ensemble"]) * len(scenarios)
    print(f"ensemble study: {runs} runs, {len(scenarios)} envs per lockstep batch; previous = 1 process x "
          f"{args.threads} threads, new = {args.workers} workers x 1 thread; load average "
          f"{os.getloadavg()[0]:.1f} at start")
    for text in args.sizes.split(","):
        size = parse_image_size(text)
        with tempfile.TemporaryDirectory() as tmp:
            models = untrained_models(Path(tmp) / "models", size)
            walls: dict[str, list[float]] = {c: [] for c in configs}
            cpus: dict[str, list[float]] = {c: [] for c in configs}
            for d in durations:
                short = [replace(s, duration=d) for s in scenarios]
                for config in configs:
                    wall, cpu = timed_study(config, models, Path(tmp) / f"{config}{d:g}", short, size,
                                            args.threads, args.workers)
                    walls[config].append(wall)
                    cpus[config].append(cpu)
                    print(f"  {text} {config:8s}: episodes of {d:g} s -> {wall:7.1f} s wall, {cpu:7.1f} CPU-s "
                          f"(load {os.getloadavg()[0]:.1f})", flush=True)
            full = {}
            for config in configs:
                if len(durations) >= 2:
                    rate, setup = np.polyfit(durations, walls[config], 1)
                    full[config] = setup + rate * EVALUATION_DURATION
                    cpu_rate, cpu_setup = np.polyfit(durations, cpus[config], 1)
                    cpu_full = cpu_setup + cpu_rate * EVALUATION_DURATION
                    print(f"{text} {config}: setup {setup:.1f} s + {rate:.2f} s per simulated second -> "
                          f"EXTRAPOLATED 720-run study at {EVALUATION_DURATION:g} s: {full[config]:.0f} s = "
                          f"{full[config] / 60:.1f} min wall; {cpu_full:.0f} CPU-s "
                          f"(= {cpu_full / 120:.1f} min on 2 idle cores if it parallelizes)")
                else:
                    full[config] = walls[config][0]
                    print(f"{text} {config}: measured {full[config]:.0f} s = {full[config] / 60:.1f} min "
                          f"(episodes of {durations[0]:g} s)")
            if {"previous", "new"} <= set(full):
                ratios = [p / n for p, n in zip(walls["previous"], walls["new"], strict=True)]
                print(f"{text}: previous / new wall = {', '.join(f'{r:.2f}x' for r in ratios)} at "
                      f"{args.durations} s; {full['previous'] / full['new']:.2f}x at {EVALUATION_DURATION:g} s")


if __name__ == "__main__":
    main()
