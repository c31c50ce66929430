"""Simulator throughput on one core: full observations, physics only, and the lockstep batch.

Prints medians over repeated timings. Run: .venv/bin/python benchmarks/sim_throughput.py
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np

from aquajepa.sim import BatchedUnderwaterEnv, SensorConfig, UnderwaterEnv, factorial_scenarios
from aquajepa.sim.sensors import noise_rng


def median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeats", type=int, default=300)
    parser.add_argument("--batch", type=int, default=120)
    args = parser.parse_args()
    os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    rng = np.random.default_rng(0)
    print(f"MuJoCo GL backend: {os.environ.get('MUJOCO_GL')}; one core")
    for h, w in ((96, 128), (48, 64)):
        sensors = SensorConfig(image_height=h, image_width=w, sonar_beams=h, sonar_bins=w)
        env = UnderwaterEnv(factorial_scenarios(1)[0], sensors)
        env.reset()

        def act():
            return rng.uniform(-0.3, 0.3, size=8)

        full = median_ms(lambda env=env: env.step(act()), args.repeats)
        physics_step = median_ms(lambda env=env: env.step(act(), observe=False), args.repeats)
        physics = median_ms(lambda env=env: env._integrate([0.0] * 6), args.repeats)
        camera = median_ms(lambda env=env: env.camera.observe(env.data, noise_rng(0, 0, "camera")), args.repeats)
        sonar = median_ms(lambda env=env: env.sonar.observe(env.data, noise_rng(0, 0, "sonar")), args.repeats)
        env.close()
        print(f"[{h}x{w}] full step (physics + all sensors + info): {full:.3f} ms  -> {1e3 / full:.0f} steps/s")
        print(f"[{h}x{w}]   camera {camera:.3f} ms, sonar {sonar:.3f} ms")
        print(f"[{h}x{w}] step without camera/sonar: {physics_step:.3f} ms -> {100 / physics_step:.0f}x real time")
        print(f"[{h}x{w}] physics only (5 substeps + hydrodynamics): {physics:.4f} ms -> "
              f"{100 / physics:.0f}x real time")
    sensors = SensorConfig(image_height=96, image_width=128)
    batch = BatchedUnderwaterEnv(factorial_scenarios(5)[:args.batch], sensors)
    batch.reset()
    actions = rng.uniform(-0.3, 0.3, size=(len(batch), 8))
    observed = median_ms(lambda: batch.step(actions), 5)
    blind = median_ms(lambda: batch.step(actions, observe=False), 10)
    batch.close()
    # The closed loop observes at 2 Hz: one observed step in five.
    per_second = 2 * observed + 8 * blind
    print(f"[batch {len(batch)} @ 96x128] observed step {observed:.1f} ms, blind step {blind:.1f} ms; "
          f"one simulated second with 2 Hz observations: {per_second:.0f} ms "
          f"({len(batch) * 1e3 / per_second:.0f} vehicle-seconds per second)")


if __name__ == "__main__":
    main()
