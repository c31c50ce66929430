"""Running (controller, batch) units of a study: in this process or in spawned worker processes."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from aquajepa.benchmark.shards import ShardStore
from aquajepa.benchmark.studies import BLIND, ORACLE, REACTIVE, ControllerSpec
from aquajepa.benchmark.trace import trace_store, write_traces
from aquajepa.control.rollout import Controller, load_checked_model, run_episodes

PROGRESS_EVERY = 10  # steps a worker batches into one progress message


class OnnxController:
    """The exported planner (``aquajepa.deploy.OnnxPlanner``) as a closed-loop controller: the
    ``--controller-backend onnx`` twin of ``PlannerController``."""

    def __init__(self, planner: Any) -> None:
        self.planner = planner

    @property
    def needs_images(self) -> bool:
        return bool(self.planner.needs_images)

    def reset(self, batch: int) -> None:
        self.planner.reset(batch)

    def act(self, obs: dict[str, np.ndarray], goal_body: np.ndarray, dvl_valid: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
        plan = self.planner.plan(obs.get("camera"), obs.get("sonar"), obs["proprio"], goal_body, dvl_valid,
                                 mask=obs["mask"])
        return plan.commands.astype(np.float64), plan.best_index


def build_controller(spec: ControllerSpec, models: dict[Path, Any], basis, trace: bool = False) -> Controller:
    """The runnable controller of ``spec`` from already loaded (checked) models, or from its
    export folder for the onnx backend (onnxruntime with as many threads as torch has); ``trace``:
    a torch learned planner keeps per-replan records (reactive, blind, oracle and onnx have none).
    The oracle carries the ``env_factory`` that builds its environments (it reads their worlds)."""
    from aquajepa.control.planner import EnsemblePredictor
    from aquajepa.control.rollout import PlannerController, ReactiveController

    if spec.method == REACTIVE:
        return ReactiveController(basis)
    if spec.method in (BLIND, ORACLE):
        from aquajepa.benchmark.diagnostics import BlindController, OracleController

        return BlindController(basis) if spec.method == BLIND else OracleController(basis, execution=spec.execution)
    if spec.onnx_dir is not None:
        import torch

        from aquajepa.deploy.planner import OnnxPlanner

        return OnnxController(OnnxPlanner(spec.onnx_dir, threads=torch.get_num_threads()))
    return PlannerController(EnsemblePredictor([models[c] for c in spec.checkpoints]), basis,
                             execution=spec.execution, trace=trace)


def run_and_store_batch(controller: Controller, spec: ControllerSpec, batch: Sequence, sensors, store: ShardStore,
                        study: str, factors: dict[str, dict[str, Any]],
                        on_step: Callable[[], None] | None = None, traces: ShardStore | None = None) -> None:
    """Run one (controller, batch) unit and write the shards of its episodes that are not done yet.
    A controller with an ``env_factory`` (the oracle) builds its own environments.

    ``traces``: where the per-replan traces go (``aquajepa.benchmark.trace``), written before
    the shards, so that with tracing a shard implies its trace; None: no tracing.
    """
    results = run_episodes(controller, batch, sensors, on_step=on_step, skip_unused_images=True,
                           env_factory=getattr(controller, "env_factory", None))
    records = getattr(controller, "trace_records", None)
    if traces is not None and records is not None:
        write_traces(traces, spec, records, results)
    for result in results:
        sid = result.scenario.scenario_id
        if store.is_done(spec, sid):
            continue
        row = {"study": study, "method": spec.method, "seed": spec.seed, "scenario_id": sid,
               **factors[sid], **result.metrics}
        store.write(spec, row, result.trajectory)


def _worker_unit(spec: ControllerSpec, batch: Sequence, threads: int, study: str,
                 factors: dict[str, dict[str, Any]], sensors, out_dir: Path, queue,
                 trace_dir: Path | None = None) -> int:
    """One (controller, batch) unit inside a worker process: load, run, write its shards (and
    traces into ``trace_dir`` when given).

    Returns the number of episodes it ran; progress (steps) goes to ``queue`` in blocks of PROGRESS_EVERY.
    """
    import torch

    from aquajepa.control.candidates import PrimitiveBasis

    torch.set_num_threads(threads)
    models = {c: load_checked_model(c, spec.method) for c in spec.checkpoints}
    controller = build_controller(spec, models, PrimitiveBasis.from_allocation(), trace=trace_dir is not None)
    pending = [0]

    def on_step() -> None:
        pending[0] += 1
        if pending[0] == PROGRESS_EVERY:
            queue.put(pending[0])
            pending[0] = 0

    run_and_store_batch(controller, spec, batch, sensors, ShardStore(out_dir), study, factors, on_step,
                        trace_store(trace_dir) if trace_dir is not None else None)
    if pending[0]:
        queue.put(pending[0])
    return len(batch)


def run_plan_in_workers(plan: Sequence, workers: int, torch_threads: int | None, study: str,
                        factors: dict[str, dict[str, Any]], sensors, out_dir: Path,
                        advance: Callable[[int], None], trace_dir: Path | None = None) -> None:
    """Run the (controller, batch) units of ``plan`` in ``workers`` spawned processes, in plan order
    (tracing into ``trace_dir`` when given).

    Each unit is whole (same environments, same inference batch) wherever it runs, so the rows
    equal a serial run's. The first failing unit cancels the rest and its error is raised.
    """
    import multiprocessing
    import queue as queue_module
    from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait

    context = multiprocessing.get_context("spawn")  # no forked copy of torch/OpenGL state
    threads = int(torch_threads) if torch_threads is not None else 1
    with context.Manager() as manager, ProcessPoolExecutor(min(workers, len(plan)), mp_context=context) as pool:
        progress = manager.Queue()
        futures = [pool.submit(_worker_unit, spec, list(batch), threads, study,
                               {s.scenario_id: factors[s.scenario_id] for s in batch}, sensors, out_dir, progress,
                               trace_dir)
                   for spec, batch in plan]

        def drain() -> None:
            while True:
                try:
                    advance(progress.get_nowait())
                except queue_module.Empty:
                    return

        try:
            pending = set(futures)
            while pending:
                done, pending = wait(pending, timeout=0.5, return_when=FIRST_EXCEPTION)
                drain()
                for future in done:
                    future.result()  # re-raise a worker's error here
        except BaseException:
            for future in futures:
                future.cancel()
            raise
        drain()
