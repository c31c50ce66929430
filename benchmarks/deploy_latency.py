"""Deployed planner latency: one decision of the torch planner against the exported one, one core.

One decision = one replan of one vehicle (B = 1): the 3-member ensemble encodes its observation
(camera and sonar 96 x 128 unless ``--image-size``) and scores the whole candidate library, and
the planner picks the argmin. torch runs it as the closed loop does (``observation_to_tensors``
+ ``RecedingHorizonPlanner.plan``: bf16 autocast encoders, the fused GroupNorm+GELU kernel when
built, ``torch.set_num_threads(1)``); onnxruntime runs the exports (``aquajepa.deploy.OnnxPlanner.plan``,
``intra_op_num_threads=1``): float32 (the fused encoders graph), int8 encoder convolutions
(``--quantize int8``) and float32 with one session per member (exports without ``encoders.onnx``),
then float32 at each further graph optimization level asked for. Untrained registry models
(weights do not change the cost), exported once to a temporary folder.

Each backend runs in its own subprocess, so its peak resident memory (VmHWM) is its own:
reported after the imports and after the runs. Prints medians (ms), the quietest of five rounds'
medians, and the torch / onnxruntime ratios; torch and the variants (at the first level) run
``--alternations`` times, alternating, and the best run of each is kept. ``--json`` writes them.

    PYTHONPATH=src .venv/bin/python benchmarks/deploy_latency.py [--repeats 50] [--image-size 96x128] \\
        [--levels all,extended,basic,disable] [--variants "fp32,int8,fp32 per-member"] [--alternations 2] \\
        [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

METHOD = "aquajepa_base"
SEEDS = (11, 22, 33)
WARMUP = 5


def peak_rss_mib() -> float:
    """This process's peak resident memory (MiB): VmHWM, which (unlike ``ru_maxrss``) starts afresh at
    exec, so a child does not report the parent's torch; ``ru_maxrss`` where /proc is absent."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


ROUNDS = 5  # the repeats are timed in this many rounds; the quietest round's median is reported too


def median_ms(fn, repeats: int) -> tuple[float, float]:
    """Median over ``repeats`` timed calls (after WARMUP untimed ones) and the lowest median of
    ROUNDS consecutive rounds (ms): on a shared machine the second shows the cost without others' load."""
    for _ in range(WARMUP):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(1e3 * (time.perf_counter() - start))
    per_round = max(1, repeats // ROUNDS)
    rounds = [statistics.median(times[i:i + per_round]) for i in range(0, repeats - per_round + 1, per_round)]
    return statistics.median(times), min(rounds)


def observation(image_size: tuple[int, int]) -> dict:
    import numpy as np

    rng = np.random.default_rng(0)
    proprio = rng.normal(size=(1, 15)).astype(np.float32)
    proprio[:, 9:13] = [1.0, 0.0, 0.0, 0.0]
    return {"camera": rng.integers(0, 256, (1, *image_size, 3), dtype=np.uint8),
            "sonar": rng.uniform(0, 1, (1, *image_size)).astype(np.float32), "proprio": proprio,
            "mask": np.ones((1, 3), np.float32), "goal_body": np.array([[4.0, 1.0, -0.5]], np.float32),
            "dvl_valid": np.array([True])}


# ------------------------------------------------------------------------------ child processes
def child_torch(models_dir: Path, image_size: tuple[int, int], repeats: int) -> dict:
    import numpy as np
    import torch

    from aquajepa.control.candidates import PrimitiveBasis
    from aquajepa.control.planner import EnsemblePredictor, RecedingHorizonPlanner
    from aquajepa.control.rollout import load_checked_model
    from aquajepa.data.windows import observation_to_tensors
    from aquajepa.models import fused

    torch.set_num_threads(1)
    after_import = peak_rss_mib()
    models = [load_checked_model(models_dir / METHOD / f"seed{s}", METHOD) for s in SEEDS]
    planner = RecedingHorizonPlanner(EnsemblePredictor(models), PrimitiveBasis.from_allocation())
    planner.reset(1)
    obs = observation(image_size)

    def decide():
        inputs = observation_to_tensors({k: obs[k] for k in ("camera", "sonar", "proprio", "mask")}, image_size)
        return planner.plan(inputs, torch.from_numpy(obs["proprio"][:, :3]), torch.from_numpy(obs["dvl_valid"]),
                            torch.from_numpy(obs["goal_body"]))

    median, quiet = median_ms(decide, repeats)
    best = int(np.asarray(decide().best_index)[0])
    return {"backend": "torch bf16", "median_ms": median, "quiet_ms": quiet, "fused_kernel": fused.load() is not None,
            "threads": torch.get_num_threads(), "rss_after_import_mib": after_import,
            "peak_rss_mib": peak_rss_mib(), "best_index": best}


def child_onnx(export_dir: Path, image_size: tuple[int, int], repeats: int, level: str) -> dict:
    import numpy as np
    import onnxruntime

    from aquajepa.deploy import OnnxPlanner

    after_import = peak_rss_mib()
    planner = OnnxPlanner(export_dir, threads=1, optimization=level)
    planner.reset(1)
    obs = observation(image_size)

    def decide():
        return planner.plan(obs["camera"], obs["sonar"], obs["proprio"], obs["goal_body"], obs["dvl_valid"],
                            mask=obs["mask"])

    median, quiet = median_ms(decide, repeats)
    feeds = {k: obs[k] for k in ("camera", "sonar", "proprio", "mask", "dvl_valid")}
    _, encoders = median_ms(lambda: planner.encode(feeds), repeats)
    state = {"latents": planner.encode(feeds), "goal_body": obs["goal_body"],
             "previous_command": np.zeros((1, 8), np.float32), "base_velocity": np.zeros((1, 3), np.float32),
             "residual": np.zeros((1, 3), np.float32)}
    _, scorer = median_ms(lambda: planner.scorer.run(None, state), repeats)
    precision = "int8 conv" if planner.quantization == "int8" else "fp32"
    layout = "" if planner.fused_encoders is not None else ", per-member"
    return {"backend": f"onnxruntime {precision} ({level}{layout})", "median_ms": median, "quiet_ms": quiet,
            "encoders_ms": encoders, "scorer_ms": scorer, "onnxruntime": onnxruntime.__version__,
            "rss_after_import_mib": after_import, "peak_rss_mib": peak_rss_mib(),
            "torch_imported": "torch" in sys.modules, "best_index": int(decide().best_index[0])}


# ------------------------------------------------------------------------------------- parent
def prepare(root: Path, image_size: tuple[int, int]) -> tuple[Path, dict[str, Path]]:
    """Untrained checkpoints of the 3 members and their exports (built once, in ``root``): float32;
    float32 without the fused encoders graph (per-member sessions, as exports before it); int8
    convolutions calibrated on a synthetic store (weights and calibration do not change the cost)."""
    import json as json_module
    import shutil

    import torch

    from aquajepa.control.export import export_planner
    from aquajepa.data.synthetic import synthetic_store
    from aquajepa.deploy.manifest import MANIFEST_FILE
    from aquajepa.models.registry import get
    from aquajepa.models.world_model import WorldModel
    from aquajepa.train.checkpoint import save_checkpoint

    models = root / "models"
    for seed in SEEDS:
        torch.manual_seed(seed)
        model = WorldModel(get(METHOD), image_size, torch.zeros(15), torch.ones(15), seed=seed)
        save_checkpoint(model, models / METHOD / f"seed{seed}", {"note": "untrained latency model"})
    checkpoints = [models / METHOD / f"seed{s}" for s in SEEDS]
    exports = {"fp32": root / "export", "int8": root / "export-int8", "fp32 per-member": root / "export-per-member"}
    export_planner(checkpoints, exports["fp32"], camera_size=image_size, sonar_size=image_size)
    store = synthetic_store(root / "store", num_episodes=5, num_ticks=20, image_size=image_size,
                            sonar_shape=image_size).path
    export_planner(checkpoints, exports["int8"], camera_size=image_size, sonar_size=image_size, quantize="int8",
                   calibration=store)
    shutil.copytree(exports["fp32"], exports["fp32 per-member"])
    manifest_path = exports["fp32 per-member"] / MANIFEST_FILE
    manifest = json_module.loads(manifest_path.read_text())
    (exports["fp32 per-member"] / manifest.pop("fused_encoders")["file"]).unlink()
    manifest_path.write_text(json_module.dumps(manifest))
    return models, exports


def run_child(args: list[str]) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, __file__, *args], capture_output=True, text=True, env=env, check=False)
    if done.returncode != 0:
        raise SystemExit(f"child {args} failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--image-size", default="96x128")
    parser.add_argument("--levels", default="all,extended,basic,disable")
    parser.add_argument("--variants", default="fp32,int8,fp32 per-member",
                        help="exports to time at the first level: fp32, int8, 'fp32 per-member'")
    parser.add_argument("--alternations", type=int, default=2, help="torch and the variants alternate this often")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--child", choices=("torch", "onnx"), help=argparse.SUPPRESS)
    parser.add_argument("--dir", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--level", default="all", help=argparse.SUPPRESS)
    args = parser.parse_args()
    h, w = (int(v) for v in args.image_size.split("x"))
    if args.child == "torch":
        print(json.dumps(child_torch(args.dir, (h, w), args.repeats)))
        return
    if args.child == "onnx":
        print(json.dumps(child_onnx(args.dir, (h, w), args.repeats, args.level)))
        return

    from aquajepa.control.candidates import NUM_CANDIDATES

    common = ["--repeats", str(args.repeats), "--image-size", args.image_size]
    with tempfile.TemporaryDirectory(prefix="deploy-latency-") as tmp:
        start = time.perf_counter()
        models, exports = prepare(Path(tmp), (h, w))
        print(f"exported {len(SEEDS)} members in {time.perf_counter() - start:.0f} s; B=1, {len(SEEDS)} members, "
              f"{NUM_CANDIDATES} candidates, {h}x{w}, one thread; {os.cpu_count()} CPUs ({platform.processor() or platform.machine()}), "
              f"load average {os.getloadavg()[0]:.1f}")
        levels = args.levels.split(",")
        variants = [("torch", models, None)] + [("onnx", exports[v], levels[0]) for v in args.variants.split(",")]
        # torch and every variant at the first level alternate (the machine's load drifts) --alternations
        # times; the best run of each is kept. The other levels run once, on float32.
        runs = []
        for _ in range(args.alternations):
            for child, folder, level in variants:
                runs.append(run_child(["--child", child, "--dir", str(folder), *(["--level", level] if level else []),
                                       *common]))
        runs += [run_child(["--child", "onnx", "--dir", str(exports["fp32"]), "--level", level, *common])
                 for level in levels[1:]]
    results: dict[str, dict] = {}
    for r in runs:
        if r["backend"] not in results or r["median_ms"] < results[r["backend"]]["median_ms"]:
            results[r["backend"]] = r
    torch_ms = results["torch bf16"]
    for r in results.values():
        extra = (f"; encoders {r['encoders_ms']:.2f}, scorer {r['scorer_ms']:.2f} (quiet)" if "scorer_ms" in r else "")
        print(f"{r['backend']:<40} median {r['median_ms']:6.2f} ms, quiet {r['quiet_ms']:6.2f} ms{extra}; torch/this "
              f"{torch_ms['median_ms'] / r['median_ms']:4.2f}x (quiet {torch_ms['quiet_ms'] / r['quiet_ms']:4.2f}x); "
              f"RSS after imports {r['rss_after_import_mib']:4.0f} MiB, peak {r['peak_rss_mib']:4.0f} MiB; "
              f"best candidate {r['best_index']}")
    if args.json:
        args.json.write_text(json.dumps({"image_size": [h, w], "members": len(SEEDS), "candidates": NUM_CANDIDATES,
                                         "repeats": args.repeats, "results": list(results.values())}, indent=1))


if __name__ == "__main__":
    main()
