"""Fail-closed episode collector: randomized training scenarios, exploration policy, parallel workers.

Each episode is simulated in a worker process (spawned: MuJoCo GL contexts do not survive a
fork), checked by ``validate_episode`` and written by the worker itself into the store's
staging area, then renamed into place. A rejected episode is reported, leaves nothing behind and
is retried with a fresh seed (``max_attempts``). Rerunning with the same settings skips
finished episodes and removes partial ones; the parent holds the store's writer lock throughout.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from aquajepa.data.exploration import ExplorationConfig, ExplorationPolicy, SafetyState
from aquajepa.data.schema import (
    CONTROL_DT,
    PRIVILEGED_FIELDS,
    STREAMS,
    Episode,
    EpisodeRejected,
    episode_attrs_to_json,
)
from aquajepa.data.store import EpisodeStore, assign_splits
from aquajepa.sim.frames import yaw_from_quaternion

TRAINING_MAX_CURRENT = 0.12  # m/s; the 0.18 m/s evaluation current stays out of training data


@dataclasses.dataclass(frozen=True)
class CollectConfig:
    """Everything that determines a collected dataset (its hash guards resumption)."""

    episodes: int = 150
    duration: float = 30.0          # s per episode
    image_size: tuple[int, int] = (96, 128)
    seed: int = 0
    max_attempts: int = 3           # tries per episode (fresh scenario seed each) before giving up
    sensors: dict[str, Any] = dataclasses.field(default_factory=dict)  # SensorConfig overrides
    exploration: ExplorationConfig = dataclasses.field(default_factory=ExplorationConfig)

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {self.episodes}")
        ticks = self.duration / CONTROL_DT
        if not math.isfinite(self.duration) or self.duration <= 0 or abs(ticks - round(ticks)) > 1e-6:
            raise ValueError(f"duration must be a positive multiple of {CONTROL_DT} s, got {self.duration}")
        if len(self.image_size) != 2 or min(self.image_size) < 8:
            raise ValueError(f"image_size must be (H, W) with both >= 8, got {self.image_size}")
        if self.max_attempts < 1:
            raise ValueError(f"max_attempts must be >= 1, got {self.max_attempts}")

    @property
    def num_ticks(self) -> int:
        return int(round(self.duration / CONTROL_DT))

    def to_dict(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["image_size"] = list(self.image_size)
        return episode_attrs_to_json(out)

    def sensor_config(self):
        from aquajepa.sim import SensorConfig

        return SensorConfig(image_height=self.image_size[0], image_width=self.image_size[1], **self.sensors)


def episode_id(index: int) -> str:
    return f"ep-{index:05d}"


def episode_seed(base_seed: int, index: int, attempt: int) -> int:
    """Scenario seed of episode ``index``'s ``attempt`` (stable, distinct across episodes and attempts)."""
    return int(np.random.SeedSequence([int(base_seed), int(index), int(attempt), 3]).generate_state(1)[0])


def training_scenario(config: CollectConfig, index: int, attempt: int):
    """The randomized training scenario; refuses evaluation-only dynamics (fail-closed)."""
    from aquajepa.sim import sample_training_scenario

    scenario = sample_training_scenario(episode_seed(config.seed, index, attempt), duration=config.duration)
    if scenario.current_speed > TRAINING_MAX_CURRENT + 1e-9:
        raise EpisodeRejected(f"scenario {scenario.scenario_id}: current {scenario.current_speed:.3f} m/s exceeds "
                              f"the training limit {TRAINING_MAX_CURRENT} m/s")
    if any(abs(e - 1.0) > 1e-9 for e in scenario.thruster_efficiency):
        raise EpisodeRejected(f"scenario {scenario.scenario_id}: actuator-efficiency shift is evaluation-only")
    return scenario


def nearest_obstacle_away(position: np.ndarray, obstacles) -> np.ndarray:
    """Unit horizontal vector (2,) from the nearest obstacle (by surface distance of its bounding
    circle) towards ``position``; zeros when there are no obstacles."""
    best, away = math.inf, np.zeros(2)
    for ob in obstacles:
        delta = np.asarray(position[:2], float) - (ob.x, ob.y)
        radius = ob.size[0] if ob.kind == "cylinder" else math.hypot(*ob.size[:2])
        distance = float(np.linalg.norm(delta)) - radius
        if distance < best:
            best = distance
            norm = float(np.linalg.norm(delta))
            away = delta / norm if norm > 1e-9 else np.array([1.0, 0.0])
    return away


def _safety_state(info: dict, layout) -> SafetyState:
    position = np.asarray(info["position"], float)
    start = np.asarray(layout.start[:3], float)
    return SafetyState(position=position, yaw=yaw_from_quaternion(info["quaternion"]),
                       clearance=float(info["min_clearance"]),
                       away_from_obstacle=nearest_obstacle_away(position, layout.obstacles),
                       seabed_z=float(layout.seabed_z), home=start)


def record_episode(config: CollectConfig, index: int, attempt: int = 0,
                   env_factory: Callable[..., Any] | None = None) -> Episode:
    """Simulate one episode: ``num_ticks`` ticks of (o_k, u_k). Raises ``EpisodeRejected`` naming
    the stream and tick when a sample is missing or the episode ends early.

    ``env_factory(scenario, sensors)`` defaults to ``UnderwaterEnv`` (tests inject faults here).
    """
    if env_factory is None:
        from aquajepa.sim import UnderwaterEnv as env_factory
    scenario = training_scenario(config, index, attempt)
    eid = episode_id(index)
    env = env_factory(scenario, config.sensor_config())
    policy = ExplorationPolicy(episode_seed(config.seed, index, attempt) ^ 0x5EED, config.exploration)
    n = config.num_ticks
    columns: dict[str, list] = {k: [] for k in ("camera", "sonar", "proprio", "mask", "dvl_valid", "commands",
                                                "time", *PRIVILEGED_FIELDS)}
    stamps: dict[str, list[float]] = {s: [] for s in STREAMS}
    try:
        obs, info = env.reset()
        for k in range(n):
            for key in ("camera", "sonar", "proprio", "mask"):
                if key not in obs:
                    raise EpisodeRejected(f"episode {eid!r}: missing {key} sample at tick {k} (t={info['time']:.3f} s)")
            for stream in STREAMS[:-1]:
                if stream not in info["stamps"]:
                    raise EpisodeRejected(f"episode {eid!r}: missing {stream} timestamp at tick {k}")
                stamps[stream].append(float(info["stamps"][stream]))
            command = policy.act(_safety_state(info, env.layout))
            stamps["command"].append(float(info["time"]))  # issued at the tick, in force until the next
            for key in ("camera", "sonar", "proprio", "mask"):
                columns[key].append(obs[key])
            columns["dvl_valid"].append(bool(info["dvl_valid"]))
            columns["commands"].append(command)
            columns["time"].append(float(info["time"]))
            obs, _, terminated, truncated, next_info = env.step(command, observe=k < n - 1)  # o_n is not stored
            for key in ("position", "quaternion", "velocity", "angular_velocity"):  # at the tick
                columns[key].append(info[key])
            columns["min_clearance"].append(info["min_clearance"])
            columns["collision"].append(bool(next_info["collision"]))  # contact while u_k was applied
            info = next_info
            if (terminated or truncated) and k < n - 1:
                raise EpisodeRejected(f"episode {eid!r}: environment ended the episode at t={info['time']:.3f} s "
                                      f"(tick {k + 1} of {n})")
    finally:
        env.close()
    shapes = {key: {np.shape(v) for v in columns[key]} for key in ("camera", "sonar")}
    for key, found in shapes.items():
        if len(found) != 1:
            raise EpisodeRejected(f"episode {eid!r}: {key} frames change shape within the episode: {sorted(found)}")
    return Episode(
        time=np.asarray(columns["time"], np.float64),
        stamps={s: np.asarray(v, np.float64) for s, v in stamps.items()},
        camera=np.stack(columns["camera"]).astype(np.uint8, copy=False),
        sonar=np.stack(columns["sonar"]).astype(np.float32, copy=False),
        proprio=np.stack(columns["proprio"]).astype(np.float32, copy=False),
        mask=np.stack(columns["mask"]).astype(np.float32, copy=False),
        dvl_valid=np.asarray(columns["dvl_valid"], bool),
        commands=np.stack(columns["commands"]).astype(np.float32, copy=False),
        privileged={k: np.asarray(columns[k], dtype=dtype) for k, (_, dtype) in PRIVILEGED_FIELDS.items()},
        attrs={"episode_id": eid, "source": "sim", "attempt": attempt, "scenario": scenario.to_dict(),
               "sensors": dataclasses.asdict(config.sensor_config()),
               "exploration": {"amplitude": policy.amplitude, **config.exploration.to_dict()}},
    )


def collect_one(store_path: str, config: CollectConfig, index: int,
                env_factory: Callable[..., Any] | None = None) -> dict[str, Any]:
    """Record and write episode ``index`` (retrying rejected attempts); returns a result record."""
    store = EpisodeStore(store_path)
    eid = episode_id(index)
    if store.has_episode(eid):
        return {"episode_id": eid, "status": "skipped", "rejections": []}
    rejections = []
    start = time.perf_counter()
    for attempt in range(config.max_attempts):
        try:
            store.write_episode(record_episode(config, index, attempt, env_factory))
            return {"episode_id": eid, "status": "written", "attempt": attempt, "rejections": rejections,
                    "seconds": time.perf_counter() - start}
        except EpisodeRejected as exc:
            rejections.append({"episode_id": eid, "attempt": attempt, "reason": str(exc)})
    return {"episode_id": eid, "status": "failed", "rejections": rejections, "seconds": time.perf_counter() - start}


def _worker(args: tuple[str, CollectConfig, int]) -> dict[str, Any]:
    return collect_one(*args)


def _limit_worker_threads() -> None:
    # Each worker is one simulator; extra BLAS/OpenMP threads only fight over the cores.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")


def collect(config: CollectConfig, out: str | os.PathLike[str], workers: int = 1, progress: bool = True,
            on_result: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Collect the dataset into ``out`` with ``workers`` processes; resumable. Returns a summary
    (counts of written, skipped and failed episodes, every rejection reason, and
    ``incomplete_found``: planned episodes found incomplete and collected again, id -> reason).
    Raises :class:`~aquajepa.data.store.StoreBusy` when another process is writing ``out``."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    ids = [episode_id(i) for i in range(config.episodes)]
    # The store's writer lock is held until the last episode is in: a second collector (or import)
    # into the same store gets StoreBusy instead of removing this one's staged episodes.
    with EpisodeStore.create(out, config.to_dict(), assign_splits(ids, config.seed)) as store:
        # Incomplete episodes (left by an older version) are not present: collected again below.
        broken = {eid: why for eid, why in store.broken_episodes().items() if eid in ids}
        store.sync_manifest()
        todo = [i for i in range(config.episodes) if not store.has_episode(ids[i])]
        results: list[dict[str, Any]] = []
        jobs = [(str(Path(out)), config, i) for i in todo]
        started = time.perf_counter()
        with _progress(progress, len(ids), len(ids) - len(todo)) as advance:
            for result in _run(jobs, workers):
                results.append(result)
                store.sync_manifest(result["rejections"])
                advance(result)
                if on_result is not None:
                    on_result(result)
        elapsed = time.perf_counter() - started
    counts = {status: sum(r["status"] == status for r in results) for status in ("written", "failed")}
    return {"path": str(out), "planned": len(ids), "skipped": len(ids) - len(todo), **counts,
            "rejections": [rej for r in results for rej in r["rejections"]],
            "failed_ids": [r["episode_id"] for r in results if r["status"] == "failed"],
            "incomplete_found": broken, "seconds": elapsed}


def _run(jobs: list[tuple[str, CollectConfig, int]], workers: int) -> Iterable[dict[str, Any]]:
    if workers == 1 or len(jobs) <= 1:
        yield from map(_worker, jobs)
        return
    import multiprocessing

    _limit_worker_threads()
    context = multiprocessing.get_context("spawn")
    pool = context.Pool(processes=min(workers, len(jobs)))
    try:
        yield from pool.imap_unordered(_worker, jobs, chunksize=1)
    except BaseException:
        pool.terminate()
        raise
    else:
        pool.close()  # normal end: workers exit on their own (killing them leaks their semaphores)
    finally:
        pool.join()


class _progress:
    """Rich progress bar over episodes (disabled: a no-op)."""

    def __init__(self, enabled: bool, total: int, done: int):
        self.enabled, self.total, self.done = enabled, total, done

    def __enter__(self) -> Callable[[dict[str, Any]], None]:
        if not self.enabled:
            return lambda result: None
        from aquajepa.progress import count_bar

        self._bar = count_bar("[bold]collect", "{task.fields[status]}")
        self._bar.__enter__()
        task = self._bar.add_task("episodes", total=self.total, completed=self.done, status="")

        def advance(result: dict[str, Any]) -> None:
            status = result["status"]
            note = f"{result['episode_id']} {status}" + (f" ({len(result['rejections'])} rejected)"
                                                           if result["rejections"] else "")
            self._bar.update(task, advance=1, status=note)
        return advance

    def __exit__(self, *exc) -> None:
        if self.enabled:
            self._bar.__exit__(*exc)
