"""Seeded synthetic episodes and stores, for tests and benchmarks that must not need the simulator.

The values are physically plausible in range and deterministic in ``seed``, not physically
consistent: use them to exercise formats, windows and training loops, never to judge a model.
"""

from __future__ import annotations

import os

import numpy as np

from aquajepa.data.schema import STREAMS, Episode
from aquajepa.data.store import EpisodeStore, assign_splits
from aquajepa.facts import CONTROL_DT


def synthetic_episode(episode_id: str, num_ticks: int = 30, image_size: tuple[int, int] = (32, 40),
                      sonar_shape: tuple[int, int] = (24, 32), seed: int = 0, t0: float = 0.0,
                      jitter: float = 0.0) -> Episode:
    """A valid :class:`Episode` of ``num_ticks`` ticks; ``jitter`` (s) perturbs tick spacing."""
    rng = np.random.default_rng(seed)
    steps = np.full(num_ticks, CONTROL_DT) + rng.uniform(-jitter, jitter, num_ticks)
    time = t0 + np.concatenate([[0.0], np.cumsum(steps[:-1])])
    height, width = image_size
    camera = rng.integers(0, 256, (num_ticks, height, width, 3), dtype=np.uint8)
    sonar = rng.random((num_ticks, *sonar_shape), dtype=np.float32)
    proprio = rng.normal(0.0, 0.2, (num_ticks, 15)).astype(np.float32)
    proprio[:, 6:9] += np.float32([0.0, 0.0, 9.81])
    quat = rng.normal(0.0, 0.05, (num_ticks, 4)) + [1.0, 0.0, 0.0, 0.0]
    proprio[:, 9:13] = (quat / np.linalg.norm(quat, axis=1, keepdims=True)).astype(np.float32)
    proprio[:, 13] = rng.uniform(1e4, 3e4, num_ticks).astype(np.float32)
    proprio[:, 14] = rng.uniform(0.5, 3.0, num_ticks).astype(np.float32)
    dvl_valid = rng.random(num_ticks) > 0.1
    proprio[~dvl_valid, 0:3] = 0.0
    proprio[~dvl_valid, 14] = 0.0
    mask = np.ones((num_ticks, 3), np.float32)
    commands = rng.uniform(-1.0, 1.0, (num_ticks, 8)).astype(np.float32)
    stamps = {s: time + rng.uniform(-0.01, 0.0, num_ticks) if s not in ("command",) else time.copy()
              for s in STREAMS}
    position = np.cumsum(rng.normal(0, 0.02, (num_ticks, 3)), axis=0)
    privileged = {"position": position, "quaternion": quat / np.linalg.norm(quat, axis=1, keepdims=True),
                  "velocity": rng.normal(0, 0.2, (num_ticks, 3)),
                  "angular_velocity": rng.normal(0, 0.1, (num_ticks, 3))}
    return Episode(time=time, stamps=stamps, camera=camera, sonar=sonar, proprio=proprio, mask=mask,
                   dvl_valid=dvl_valid, commands=commands, privileged=privileged,
                   attrs={"episode_id": episode_id, "source": "synthetic", "scenario": {"seed": seed}})


def synthetic_store(path: str | os.PathLike[str], num_episodes: int = 10, num_ticks: int = 30,
                    image_size: tuple[int, int] = (32, 40), sonar_shape: tuple[int, int] = (24, 32),
                    seed: int = 0) -> EpisodeStore:
    """Write a store of ``num_episodes`` synthetic episodes split 80/10/10; returns it (writer lock released)."""
    ids = [f"syn-{i:05d}" for i in range(num_episodes)]
    config = {"generator": "synthetic", "num_episodes": num_episodes, "num_ticks": num_ticks,
              "image_size": list(image_size), "sonar_shape": list(sonar_shape), "seed": seed}
    with EpisodeStore.create(path, config, assign_splits(ids, seed)) as store:
        for i, eid in enumerate(ids):
            if not store.has_episode(eid):
                store.write_episode(synthetic_episode(eid, num_ticks, image_size, sonar_shape,
                                                      seed=seed * 100003 + i, t0=100.0 * i))
        store.sync_manifest()
    return store
