"""Collection throughput (episodes per minute, all sensors) and window-loading speed (samples/s).

    .venv/bin/python benchmarks/collect_throughput.py [--episodes 8] [--workers 2] [--image-size 96x128]

Collects a small corpus of full-length (30 s) episodes into a temporary store, extrapolates to the
paper's 150 x 30 s corpus, then times WindowDataset decoding and batch assembly at batch 64.
Speeds are medians over repeats; the loading figure is compared with what training consumes
(batch 64 per ~0.2 s bf16 step at 96x128 on 2 cores, ../shared/REFERENCE.md).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

TRAIN_STEP_S = 0.23  # bf16 step at 96x128, batch 64, 2 threads (REFERENCE.md)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--image-size", default="96x128")
    parser.add_argument("--batches", type=int, default=40)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()

    import torch

    from aquajepa.data.collect import CollectConfig, collect
    from aquajepa.data.windows import WindowDataset

    torch.set_num_threads(args.threads)
    height, width = (int(v) for v in args.image_size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "corpus"
        config = CollectConfig(episodes=args.episodes, duration=args.duration, image_size=(height, width))
        per_episode: list[float] = []
        start = time.perf_counter()
        summary = collect(config, out, workers=args.workers, progress=False,
                          on_result=lambda r: per_episode.append(r.get("seconds", float("nan"))))
        wall = time.perf_counter() - start
        rate = summary["written"] / wall * 60.0
        size_mb = sum(p.stat().st_size for p in out.rglob("*") if p.is_file()) / 1e6
        print(f"collect: {summary['written']} episodes x {args.duration:.0f} s at {height}x{width}, all sensors, "
              f"{args.workers} workers: {wall:.1f} s wall (incl. worker start-up)")
        print(f"  episodes/minute: {rate:.1f}; median seconds/episode in a worker: "
              f"{statistics.median(per_episode):.2f}")
        print(f"  extrapolated 150 x 30 s corpus: {150 * args.duration / 30.0 / rate:.1f} min "
              f"(target <= 10 min); store {size_mb / summary['written']:.1f} MB/episode on disk")
        if summary["rejections"]:
            print(f"  rejected attempts: {len(summary['rejections'])}")

        t0 = time.perf_counter()
        dataset = WindowDataset(out, "train", image_size=(height, width))
        load_s = time.perf_counter() - t0
        frames = dataset.num_frames
        print(f"windows: {len(dataset)} train windows from {frames} frames; decode+cache {load_s:.2f} s "
              f"({frames / load_s:.0f} frames/s)")
        rng = np.random.default_rng(0)
        batch_rates, loader_rates, item_rates = [], [], []
        for _ in range(3):
            t0 = time.perf_counter()
            for _ in range(args.batches):
                dataset.get_batch(rng.integers(0, len(dataset), 64))
            batch_rates.append(args.batches * 64 / (time.perf_counter() - t0))
            t0 = time.perf_counter()
            for i, _ in enumerate(dataset.batch_loader(batch_size=64, seed=1)):
                if i + 1 == args.batches:
                    break
            loader_rates.append((i + 1) * 64 / (time.perf_counter() - t0))
            loader = torch.utils.data.DataLoader(dataset, batch_size=64, shuffle=True, num_workers=0)
            t0 = time.perf_counter()
            for i, _ in enumerate(loader):
                if i + 1 == max(1, args.batches // 4):
                    break
            item_rates.append((i + 1) * 64 / (time.perf_counter() - t0))
        consumed = 64 / TRAIN_STEP_S
        print(f"  get_batch(64): median {statistics.median(batch_rates):.0f} samples/s "
              f"= {statistics.median(batch_rates) / consumed:.0f}x what a {TRAIN_STEP_S} s training step consumes "
              f"({consumed:.0f} samples/s)")
        print(f"  batch_loader(64) (DataLoader over index lists): median {statistics.median(loader_rates):.0f} "
              f"samples/s = {statistics.median(loader_rates) / consumed:.0f}x")
        print(f"  DataLoader(items, batch 64, default collate): median {statistics.median(item_rates):.0f} samples/s "
              f"= {statistics.median(item_rates) / consumed:.0f}x")


if __name__ == "__main__":
    main()
