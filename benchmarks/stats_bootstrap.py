"""Time the paired bootstrap: 10,000 draws over 120 paired episodes (24 cells x 5 replicates).

Prints the median wall time of the vectorized cell-stratified bootstrap, of the seed-wise
hierarchical bootstrap (3 seeds x 120) and of a per-draw Python-loop reference implementation in
the same process (run on fewer draws and scaled to 10,000), and the speed-up ratio.

    .venv/bin/python benchmarks/stats_bootstrap.py [--repeats 15]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from aquajepa.evaluation.stats import hierarchical_bootstrap, stratified_bootstrap

N_DRAWS = 10_000
N_CELLS, REPLICATES = 24, 5


def loop_reference(values: np.ndarray, cells: np.ndarray, n_draws: int, seed: int) -> np.ndarray:
    """The obvious implementation: for each draw, for each cell, resample and average."""
    rng = np.random.default_rng(seed)
    members = [np.flatnonzero(cells == c) for c in np.unique(cells)]
    out = np.empty(n_draws)
    for d in range(n_draws):
        out[d] = np.mean([values[rng.choice(m, size=m.size)].mean() for m in members])
    return out


def median_seconds(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    cells = np.repeat(np.arange(N_CELLS), REPLICATES)
    diffs = rng.normal(-0.2, 0.3, cells.size)
    seedwise = rng.normal(-0.1, 0.3, (3, cells.size))
    stratified_bootstrap(diffs, cells, 100, 0)  # warm-up

    stratified = median_seconds(lambda: stratified_bootstrap(diffs, cells, N_DRAWS, 1), args.repeats)
    five_rows = median_seconds(lambda: stratified_bootstrap(np.stack([diffs] * 5), cells, N_DRAWS, 1),
                               args.repeats)
    hierarchical = median_seconds(lambda: hierarchical_bootstrap(seedwise, cells, N_DRAWS, 1), args.repeats)
    loop_draws = 500
    loop = median_seconds(lambda: loop_reference(diffs, cells, loop_draws, 1), 3) * N_DRAWS / loop_draws

    print(f"episodes {cells.size} ({N_CELLS} cells x {REPLICATES}), draws {N_DRAWS:,}, repeats {args.repeats}")
    print(f"stratified bootstrap, 1 outcome row        median {stratified * 1e3:8.1f} ms")
    print(f"stratified bootstrap, 5 comparator rows    median {five_rows * 1e3:8.1f} ms")
    print(f"hierarchical bootstrap, 3 seeds x 120      median {hierarchical * 1e3:8.1f} ms")
    print(f"per-draw loop reference (scaled from {loop_draws}) median {loop * 1e3:8.1f} ms")
    print(f"speed-up of the vectorized stratified bootstrap over the loop: {loop / stratified:.0f}x")


if __name__ == "__main__":
    main()
