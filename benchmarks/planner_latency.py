"""Planner latency: one environment with a 3-member ensemble and the full candidate library on one
core, and 120 environments batched. Untrained registry models (weights do not change the cost).

Prints medians (ms) of: the planner math alone (library + cost + argmin); scoring the library
from already encoded observations (3 members' transition + heads + cost: the per-candidate
work); a full replan including encoding every observation by every member (fp32 and bf16
autocast); the action summary of the whole library (``nn.GRU`` over every B x C row, the
previous path, against the unrolled GRU over the distinct candidate columns); and the explicit
ensemble std against ``torch.var``.

    .venv/bin/python benchmarks/planner_latency.py [--threads 1] [--image-size 96x128] [--repeats 30]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from aquajepa.control.candidates import NUM_CANDIDATES, PrimitiveBasis, build_candidates
from aquajepa.control.planner import (
    RecedingHorizonPlanner,
    candidate_costs,
    desired_velocity,
    ensemble_std,
    predicted_final_velocity,
    select_sequence,
)
from aquajepa.facts import TRAINING_SEEDS
from aquajepa.models.registry import get
from aquajepa.models.world_model import WorldModel, candidate_action_summary


def median_ms(fn, repeats: int, warmup: int = 3) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


class Ensemble:
    """predict_candidates of each member stacked to (M, B, C, ...), with a chosen autocast setting."""

    def __init__(self, models, amp: bool):
        self.models, self.amp, self.image_size = models, amp, models[0].image_size

    def __call__(self, inputs, candidates, dt):
        outs = [m.predict_candidates(inputs, candidates, dt, amp=self.amp) for m in self.models]
        return {k: torch.stack([o[k] for o in outs]) for k in ("dv", "sonar_profile")}


def measure(batch: int, models, basis, image_size, repeats: int) -> str:
    h, w = image_size
    gen = torch.Generator().manual_seed(0)
    goal = torch.randn(batch, 3, generator=gen) * 4
    prev = torch.rand(batch, 8, generator=gen) * 0.6 - 0.3
    vel = torch.randn(batch, 3, generator=gen) * 0.2
    dv = torch.randn(3, batch, NUM_CANDIDATES, 3, generator=gen) * 0.1
    profile = torch.rand(3, batch, NUM_CANDIDATES, 32, generator=gen)
    residual = torch.zeros(batch, 3)
    inputs = {"camera": torch.rand(batch, 3, h, w, generator=gen), "sonar": torch.rand(batch, 1, h, w, generator=gen),
              "proprio": torch.randn(batch, 15, generator=gen), "mask": torch.ones(batch, 3)}

    def cost_and_argmin(cands, dv_members, profiles):
        costs = candidate_costs(predicted_final_velocity(vel, dv_members, residual), profiles, cands, prev,
                                desired_velocity(goal))
        return select_sequence(costs, cands)

    def math_only():
        return cost_and_argmin(build_candidates(basis, goal, prev, vel), dv, profile)

    with torch.inference_mode():
        latents = [m.encode(inputs).z for m in models]  # one encoding per observation and member

    def score_from_latents():
        cands = build_candidates(basis, goal, prev, vel)
        flat = cands.reshape(batch * NUM_CANDIDATES, 5, 8)
        dt = torch.full((batch * NUM_CANDIDATES, 1), 0.5)
        with torch.inference_mode():
            outs = [m.heads(m.transition(z.repeat_interleave(NUM_CANDIDATES, 0), flat, dt))
                    for m, z in zip(models, latents, strict=True)]
        return cost_and_argmin(cands, torch.stack([o["dv"].reshape(batch, NUM_CANDIDATES, 3) for o in outs]),
                               torch.stack([o["sonar_profile"].reshape(batch, NUM_CANDIDATES, 32) for o in outs]))

    line = [f"B={batch:<4d} planner math {median_ms(math_only, repeats):8.3f} ms",
            f"score library from latents {median_ms(score_from_latents, repeats):8.2f} ms"]
    valid = torch.ones(batch, dtype=torch.bool)
    for amp in (False, True):
        planner = RecedingHorizonPlanner(Ensemble(models, amp), basis)
        planner.reset(batch)
        t = median_ms(lambda planner=planner: planner.plan(inputs, vel, valid, goal), repeats)
        line.append(f"full replan {'bf16' if amp else 'fp32'} {t:9.2f} ms")
    gru = models[0].action_encoder
    cands = build_candidates(basis, goal, prev, vel)
    with torch.inference_mode():
        legacy = median_ms(lambda: gru(cands.reshape(batch * NUM_CANDIDATES, 5, 8))[1][-1], repeats)
        unrolled = median_ms(lambda: candidate_action_summary(gru, cands), repeats)
    line.append(f"action summary nn.GRU {legacy:.2f} ms vs distinct columns {unrolled:.2f} ms "
                f"({legacy / unrolled:.1f}x)")
    return " | ".join(line)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--image-size", default="96x128")
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--batch", type=int, default=120)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    h, w = (int(v) for v in args.image_size.split("x"))
    basis = PrimitiveBasis.from_allocation()
    models = []
    for seed in TRAINING_SEEDS:
        torch.manual_seed(seed)
        models.append(WorldModel(get("aquajepa_base"), (h, w), torch.zeros(15), torch.ones(15), seed=seed).eval())
    print(f"threads={args.threads} image={h}x{w} candidates={NUM_CANDIDATES} members=3 horizon=5")
    print(measure(1, models, basis, (h, w), args.repeats))
    print(measure(args.batch, models, basis, (h, w), max(3, args.repeats // 6)))
    values = torch.randn(3, args.batch, NUM_CANDIDATES, 3)
    explicit = median_ms(lambda: ensemble_std(values), args.repeats)
    builtin = median_ms(lambda: values.var(dim=0, unbiased=False).sqrt().sum(-1), args.repeats)
    print(f"ensemble std over (3, {args.batch}, {NUM_CANDIDATES}, 3): explicit {explicit:.3f} ms, "
          f"torch.var {builtin:.3f} ms, ratio {builtin / explicit:.1f}x")


if __name__ == "__main__":
    main()
