"""Training throughput (samples/s) at batch 64 and peak memory, per image size and precision.

Each (size, precision) runs in a fresh subprocess. Inside it, the project's training step
(``aquajepa.train.trainer``: channels-last encoders with the fused GroupNorm+GELU CPU kernel,
fused AdamW, one foreach EMA op, channels-last batches gathered with ``get_batch``, float32 GRU
outside autocast, bias-free convolutions before GroupNorm) and a straightforward step (PyTorch's
NCHW GroupNorm and GELU, AdamW's default per-tensor loop on CPU, a per-tensor EMA loop,
DataLoader collation of single items, conv biases, the GRU left under autocast; same loss with
the three action branches sharing one encoder pass) alternate step by step, so that the ratio is robust
to other load on a shared machine (``--threads 1`` is the most robust there). Reported: median step time over the timed steps, samples/s, the ratio,
and the peak RSS of the subprocess measured before the straightforward model is built.

    .venv/bin/python benchmarks/train_throughput.py --threads 2 --steps 6
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

ISSUE_BASELINE = {(96, 128): 283.0, (48, 64): 771.0}  # bf16 samples/s, straightforward impl (issue 4)


def _peak_rss_mib() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _load_average() -> str:
    """The 1-minute load average: single figures on a shared 2-core machine swing with it."""
    try:
        with open("/proc/loadavg") as handle:
            return handle.read().split()[0]
    except OSError:
        return "-"


def build_straightforward(model):
    """The straightforward variant of ``model``: conv biases, and its GRU run under autocast."""
    import copy
    import types

    import torch
    from torch import nn

    for module in model.encoder.modules():
        if isinstance(module, nn.Conv2d):
            module.bias = nn.Parameter(torch.zeros(module.out_channels, device=module.weight.device))
    if model.target_encoder is not None:
        model.target_encoder = copy.deepcopy(model.encoder).requires_grad_(False)

    def transition(self, z, actions, dt):
        _, q = self.action_encoder(actions)
        return self.predictor(torch.cat([z, q[-1].to(z.dtype), dt.reshape(-1, 1).to(z.dtype)], dim=1))

    if model.action_encoder is not None:
        model.transition = types.MethodType(transition, model)
    return model


def run_one(height: int, width: int, precision: str, threads: int, steps: int, warmup: int, method: str,
            device: str) -> dict:
    import contextlib

    import torch

    from aquajepa.models import fused
    from aquajepa.models.registry import get
    from aquajepa.models.world_model import EMA_MOMENTUM, WorldModel
    from aquajepa.train.batches import iterate_batches
    from aquajepa.train.objective import training_losses
    from aquajepa.train.synthetic import SyntheticWindowDataset
    from aquajepa.train.trainer import make_optimizer

    torch.set_num_threads(threads)
    batch_size = 64
    dev = torch.device(device)
    amp = precision == "bf16"
    data = SyntheticWindowDataset(4 * batch_size, (height, width), seed=0)

    def build(seed: int) -> WorldModel:
        torch.manual_seed(seed)
        return WorldModel(get(method), (height, width), data.proprio_mean, data.proprio_std, seed=seed).to(dev)

    def batches_fast():
        while True:
            yield from iterate_batches(data, batch_size, shuffle=True, generator=torch.Generator().manual_seed(0),
                                       drop_last=True)

    def batches_plain():
        while True:
            yield from torch.utils.data.DataLoader(data, batch_size=batch_size, shuffle=True, drop_last=True)

    def step(model, optimizer, batches, ema) -> float:
        start = time.perf_counter()
        batch = {k: v.to(dev) for k, v in next(batches).items()}
        # The straightforward step uses PyTorch's GroupNorm and GELU (NCHW), not the fused kernel.
        kernels = contextlib.nullcontext() if model is fast else fused.disabled()
        with kernels, torch.autocast(dev.type, dtype=torch.bfloat16, enabled=amp):
            loss = training_losses(model, batch, generator)["total"]
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        ema(model)
        if dev.type == "cuda":
            torch.cuda.synchronize()
        return time.perf_counter() - start

    def ema_plain(model: WorldModel) -> None:
        if model.target_encoder is None:
            return
        with torch.no_grad():
            for target, online in zip(model.target_encoder.parameters(), model.encoder.parameters(), strict=True):
                target.mul_(EMA_MOMENTUM).add_(online, alpha=1.0 - EMA_MOMENTUM)

    generator = torch.Generator(device=dev).manual_seed(0)
    fast = build(0)
    fast_opt = make_optimizer(fast, 3e-4, 1e-4)
    fast_batches = batches_fast()
    for _ in range(warmup):
        step(fast, fast_opt, fast_batches, WorldModel.update_target)
    peak_rss = _peak_rss_mib()
    peak_cuda = torch.cuda.max_memory_allocated() / 2**20 if dev.type == "cuda" else None

    plain = build_straightforward(build(0))
    params = [p for p in plain.parameters() if p.requires_grad]
    plain_opt = torch.optim.AdamW(params, lr=3e-4, weight_decay=1e-4, foreach=False)
    plain_batches = batches_plain()
    for _ in range(warmup):
        step(plain, plain_opt, plain_batches, ema_plain)
    times = {"fast": [], "plain": []}
    for _ in range(steps):
        times["fast"].append(step(fast, fast_opt, fast_batches, WorldModel.update_target))
        times["plain"].append(step(plain, plain_opt, plain_batches, ema_plain))
    fast_s, plain_s = statistics.median(times["fast"]), statistics.median(times["plain"])
    return {"size": f"{height}x{width}", "precision": precision, "method": method, "threads": threads,
            "step_s": fast_s, "samples_per_s": batch_size / fast_s,
            "plain_samples_per_s": batch_size / plain_s, "ratio_vs_plain": plain_s / fast_s,
            "peak_rss_mib": peak_rss, "peak_cuda_mib": peak_cuda}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="96x128,48x64")
    parser.add_argument("--precisions", default="bf16,fp32")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=6, help="timed steps per implementation")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--method", default="aquajepa_robust")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--one", help=argparse.SUPPRESS)  # internal: run one config, print JSON
    args = parser.parse_args()
    if args.one:
        height, width, precision = args.one.split(":")
        result = run_one(int(height), int(width), precision, args.threads, args.steps, args.warmup, args.method,
                         args.device)
        print(json.dumps(result))
        return
    print(f"method {args.method}, batch 64, {args.threads} thread(s), {args.steps} timed steps each, medians; "
          f"load average at start {_load_average()}")
    print("  optimized = project step: channels-last encoders + fused GroupNorm+GELU kernel, fused AdamW, "
          "foreach EMA, get_batch gathering, bias-free convs, fp32 GRU")
    print("  plain     = straightforward step in the same process: PyTorch NCHW GroupNorm/GELU, per-tensor AdamW "
          "and EMA loops, DataLoader collation, conv biases, GRU under autocast")
    print(f"{'size':>7} {'prec':>5} {'step ms':>8} {'samples/s':>10} {'plain/s':>8} {'x plain':>8} "
          f"{'x issue':>8} {'peak RSS MiB':>13} {'load':>5}")
    for size in args.sizes.split(","):
        height, width = (int(v) for v in size.split("x"))
        for precision in args.precisions.split(","):
            command = [sys.executable, __file__, "--one", f"{height}:{width}:{precision}", "--threads",
                       str(args.threads), "--steps", str(args.steps), "--warmup", str(args.warmup), "--method",
                       args.method, "--device", args.device]
            output = subprocess.run(command, check=True, capture_output=True, text=True).stdout
            r = json.loads(output.strip().splitlines()[-1])
            issue = ISSUE_BASELINE.get((height, width)) if precision == "bf16" else None
            versus_issue = f"{r['samples_per_s'] / issue:8.2f}" if issue else f"{'-':>8}"
            print(f"{r['size']:>7} {precision:>5} {1000 * r['step_s']:8.0f} {r['samples_per_s']:10.0f} "
                  f"{r['plain_samples_per_s']:8.0f} {r['ratio_vs_plain']:8.2f} {versus_issue} "
                  f"{r['peak_rss_mib']:13.0f} {_load_average():>5}", flush=True)


if __name__ == "__main__":
    main()
