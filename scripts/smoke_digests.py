"""Digests of the smoke preset's results by value: proof that a refactoring changed no number.

Runs ``aquajepa reproduce --preset smoke`` (the package found on ``--src`` or the current
``sys.path``; each pipeline job is pinned to one torch/OpenMP thread by its one-CPU grant, and
the driver's variables are pinned here too) into a fresh directory and hashes what the run
computed, independently of the package's own readers (zarr, safetensors, pandas and numpy only,
so the same script measures code before and after a restructuring):

- ``data``: every decoded array of every collected episode (dtype, shape, bytes);
- ``weights``: every checkpoint's safetensors tensors (name, dtype, shape, bytes);
- ``training``: every checkpoint's ``metrics.json`` (selection and per-epoch history);
- ``prediction``: ``prediction/metrics.parquet`` rows as canonical CSV;
- ``closed_loop/<study>``: the merged per-episode table without ``wall_time`` (a timing);
- ``episodes``: every closed-loop episode's saved trajectory arrays (decoded ``.npz``), those of
  the calibration study apart (``episodes/calibration``);
- ``overviews``: the report's trajectory-overview scene files.

Raw Parquet and ``.npz`` bytes are not hashed: Parquet embeds the writer's version and npz zip
entries their time stamps. Usage::

    python scripts/smoke_digests.py [--src SRC_DIR] [--out RUN_DIR] [--detail FILE.json]

prints one JSON object ``{group: sha256}``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SMOKE_PRESET = REPO / "configs" / "smoke.yaml"
THREAD_VARIABLES = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
DIAGNOSTIC_STUDIES = ("calibration",)  # studies whose episodes form their own digest group


def run_smoke(out: Path, src: Path | None = None, workers: int = 2, timeout: float = 1800) -> None:
    """``aquajepa reproduce --preset smoke --out out`` in a subprocess; ``src`` goes first on PYTHONPATH."""
    env = dict(os.environ)
    env.update({var: "1" for var in THREAD_VARIABLES})
    if src is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(src), *filter(None, [env.get("PYTHONPATH")])])
    command = [sys.executable, "-c", "from aquajepa.cli import main; main()", "reproduce",
               "--preset", str(SMOKE_PRESET), "--out", str(out), "--workers", str(workers), "--quiet"]
    done = subprocess.run(command, env=env, capture_output=True, text=True, timeout=timeout)
    if done.returncode != 0:
        raise RuntimeError(f"smoke run failed ({done.returncode}):\n{done.stdout[-2000:]}\n{done.stderr[-4000:]}")


def _array_digest(digest: hashlib._Hash, name: str, array: np.ndarray) -> None:
    array = np.ascontiguousarray(array)
    digest.update(f"{name}\0{array.dtype.str}\0{array.shape}\0".encode())
    digest.update(array.tobytes() if array.dtype != object else repr(array.tolist()).encode())


def _frame_bytes(path: Path, drop: tuple[str, ...] = ()) -> bytes:
    import pandas as pd

    frame = pd.read_parquet(path).drop(columns=list(drop), errors="ignore")
    dtypes = ",".join(f"{c}:{t}" for c, t in frame.dtypes.items())
    return (dtypes + "\n" + frame.to_csv(index=False)).encode()


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def detail_digests(run: Path) -> dict[str, str]:
    """``{item: sha256}`` of every result item (names relative to the run directory)."""
    import zarr
    from safetensors.numpy import load_file

    items: dict[str, str] = {}
    episodes = run / "data" / "store" / "episodes"
    for episode in sorted(p for p in episodes.iterdir() if p.is_dir()):
        group = zarr.open_group(str(episode), mode="r")
        for name, array in sorted(group.members(max_depth=None)):
            if isinstance(array, zarr.Array):
                digest = hashlib.sha256()
                _array_digest(digest, name, np.asarray(array[...]))
                items[f"data/{episode.name}/{name}"] = digest.hexdigest()
    for weights in sorted((run / "models").glob("*/seed*/model.safetensors")):
        digest = hashlib.sha256()
        for name, tensor in sorted(load_file(str(weights)).items()):
            _array_digest(digest, name, tensor)
        items[f"weights/{weights.parent.relative_to(run / 'models')}"] = digest.hexdigest()
        items[f"training/{weights.parent.relative_to(run / 'models')}"] = _sha(
            (weights.parent / "metrics.json").read_bytes())
    items["prediction/metrics"] = _sha(_frame_bytes(run / "prediction" / "metrics.parquet"))
    for table in sorted((run / "closed_loop").glob("*.parquet")):
        items[f"closed_loop/{table.stem}"] = _sha(_frame_bytes(table, drop=("wall_time",)))
    for artifact in sorted((run / "artifacts").iterdir()):
        record = json.loads((artifact / "_job.json").read_text())
        if record["stage"] != "closed_loop" or not (artifact / "study" / "shards").is_dir():
            continue
        for path in sorted((artifact / "study" / "shards").glob("*/seed*/*.npz")):
            digest = hashlib.sha256()
            with np.load(path) as arrays:
                for name in sorted(arrays.files):
                    _array_digest(digest, name, arrays[name])
            items[f"episodes/{record['params']['study']}/{path.relative_to(artifact / 'study' / 'shards')}"] = (
                digest.hexdigest())
    for overview in sorted((run / "closed_loop" / "trajectories").glob("*.json")):
        items[f"overviews/{overview.name}"] = _sha(overview.read_bytes())
    return items


def group_digests(items: Mapping[str, str]) -> dict[str, str]:
    """One sha256 per group (``data``, ``weights``, ..., ``closed_loop/<study>``) over its items.

    The episodes of a diagnostic study (``DIAGNOSTIC_STUDIES``) are a group of their own,
    ``episodes/<study>``, so that adding or changing one leaves the paper studies' digest alone."""
    groups: dict[str, hashlib._Hash] = {}
    counts: dict[str, int] = {}
    for name in sorted(items):
        head, _, rest = name.partition("/")
        study = rest.partition("/")[0]
        group = name if head == "closed_loop" else (
            f"episodes/{study}" if head == "episodes" and study in DIAGNOSTIC_STUDIES else head)
        groups.setdefault(group, hashlib.sha256()).update(f"{rest}\0{items[name]}\n".encode())
        counts[group] = counts.get(group, 0) + 1
    return {f"{group} ({counts[group]})": digest.hexdigest() for group, digest in sorted(groups.items())}


def smoke_digests(src: Path | None = None, out: Path | None = None) -> tuple[dict[str, str], dict[str, str]]:
    """Run the smoke preset (into ``out``, else a temporary directory) -> (group digests, item digests)."""
    with tempfile.TemporaryDirectory(prefix="smoke-digests-") as scratch:
        run = Path(out) if out is not None else Path(scratch) / "run"
        run_smoke(run, src)
        items = detail_digests(run)
    return group_digests(items), items


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--src", type=Path, help="source directory put first on PYTHONPATH (e.g. /tmp/pre/src)")
    parser.add_argument("--out", type=Path, help="run directory to keep (default: a temporary one)")
    parser.add_argument("--detail", type=Path, help="also write every item's digest to this JSON file")
    args = parser.parse_args()
    groups, items = smoke_digests(args.src, args.out)
    if args.detail:
        args.detail.write_text(json.dumps(items, indent=1, sort_keys=True))
    print(json.dumps(groups, indent=1))


if __name__ == "__main__":
    main()
