"""GroupNorm + GELU as one fused CPU kernel on channels-last activations (a speed-up, same math).

``group_norm_gelu(x, norm)`` computes ``F.gelu(norm(x))`` for an ``nn.GroupNorm`` module. On CPU,
when the C++ kernel (``kernels/group_norm_gelu.cpp``) is built, it runs one fused pass over a
channels-last tensor; otherwise, and on other devices, it calls PyTorch's own ops. The kernel is
compiled on first use with ``torch.utils.cpp_extension`` (g++ and ninja; ``setup.sh`` builds it
once) into a per-CPU build directory, since it is tuned with ``-march=native``. Set
``AQUAJEPA_FUSED_KERNELS=0`` to use PyTorch's ops only. If the build fails, a warning names the
cause and training continues on the PyTorch path (slower, same results up to rounding).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import platform
import sys
import warnings
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import torch
import torch.nn.functional as F
from torch import nn

DISABLE_ENV = "AQUAJEPA_FUSED_KERNELS"
_SOURCE = Path(__file__).with_name("kernels") / "group_norm_gelu.cpp"
# -fopenmp: at::parallel_for runs on PyTorch's OpenMP pool only when the extension is built with it.
_CFLAGS = ["-O3", "-march=native", "-mprefer-vector-width=512", "-fopenmp"]
_extension: ModuleType | None = None
_load_error: str | None = None
_loaded = False
_suspended = 0  # > 0 inside ``disabled()``


def _cpu_fingerprint() -> str:
    """A short hash of the CPU model and flags: a kernel built with -march=native for one CPU may not
    run on another (a cluster's shared home directory holds one build per CPU kind)."""
    description = platform.machine()
    try:
        with open("/proc/cpuinfo") as handle:
            lines = [line for line in handle if line.startswith(("model name", "flags"))]
        description += "".join(sorted(set(lines)))
    except OSError:
        pass
    return hashlib.sha256(description.encode()).hexdigest()[:10]


def enabled() -> bool:
    """False when ``AQUAJEPA_FUSED_KERNELS=0`` asks for PyTorch's ops only, or inside ``disabled()``."""
    return _suspended == 0 and os.environ.get(DISABLE_ENV, "1").strip().lower() not in ("0", "false", "no", "off")


@contextlib.contextmanager
def disabled() -> Iterator[None]:
    """Use PyTorch's ops inside this block (benchmarks and tests compare the two paths)."""
    global _suspended
    _suspended += 1
    try:
        yield
    finally:
        _suspended -= 1


def _put_ninja_on_path() -> None:
    """torch's extension builder runs ``ninja`` from PATH; the pip package's binary lives in the
    virtual environment, which is not on PATH when ``.venv/bin/aquajepa`` is run directly."""
    try:
        import ninja
    except ImportError:
        return
    bin_dir = getattr(ninja, "BIN_DIR", None)
    if bin_dir and bin_dir not in os.environ.get("PATH", "").split(os.pathsep):
        os.environ["PATH"] = bin_dir + os.pathsep + os.environ.get("PATH", "")


def _announce_build(name: str) -> None:
    """Say so on stderr when the kernel is about to be compiled (a ~30 s pause otherwise unexplained)."""
    try:
        from torch.utils.cpp_extension import _get_build_directory

        if (Path(_get_build_directory(name, verbose=False)) / f"{name}.so").is_file():
            return
    except Exception:  # noqa: BLE001  (a private helper: if it changes, just build quietly)
        return
    print("aquajepa: building the fused GroupNorm+GELU CPU kernel (once per CPU kind, ~30 s)", file=sys.stderr,
          flush=True)


def load(verbose: bool = False) -> ModuleType | None:
    """The compiled kernel module, building it on first call; None when disabled or unbuildable."""
    global _extension, _load_error, _loaded
    if not enabled():
        return None
    if _loaded:
        return _extension
    _loaded = True
    try:
        from torch.utils.cpp_extension import load as load_extension

        _put_ninja_on_path()
        source_hash = hashlib.sha256(_SOURCE.read_bytes() + " ".join(_CFLAGS).encode()).hexdigest()[:8]
        name = f"aquajepa_gn_gelu_{source_hash}_{_cpu_fingerprint()}"
        _announce_build(name)
        _extension = load_extension(name=name, sources=[str(_SOURCE)], verbose=verbose, extra_cflags=_CFLAGS)
    except Exception as error:  # noqa: BLE001  (any build failure means: fall back, and say why)
        _load_error = f"{type(error).__name__}: {str(error).strip().splitlines()[-1] if str(error).strip() else ''}"
        warnings.warn(f"aquajepa: the fused GroupNorm+GELU CPU kernel could not be built ({_load_error}); "
                      f"training uses PyTorch's ops instead (slower). Needs g++ and ninja; set {DISABLE_ENV}=0 "
                      "to silence this.", RuntimeWarning, stacklevel=2)
        _extension = None
    return _extension


def load_error() -> str | None:
    """Why the kernel is unavailable (None if it loaded or was never tried)."""
    return _load_error


def use_fused(x: torch.Tensor) -> bool:
    """Whether ``group_norm_gelu`` takes the fused path for a tensor like ``x`` (CPU, float32/bf16)."""
    return x.device.type == "cpu" and x.dtype in (torch.float32, torch.bfloat16) and load() is not None


class _GroupNormGelu(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor, groups: int, eps: float):
        extension = load()
        nhwc = x.permute(0, 2, 3, 1).contiguous()  # a view for channels-last x
        out, mean, rstd = extension.forward(nhwc, weight.float().contiguous(), bias.float().contiguous(),
                                            groups, eps)
        ctx.save_for_backward(nhwc, weight, bias, mean, rstd)
        ctx.groups, ctx.extension = groups, extension
        return out.permute(0, 3, 1, 2)

    @staticmethod
    def backward(ctx, grad_out: torch.Tensor):
        nhwc, weight, bias, mean, rstd = ctx.saved_tensors
        grad_nhwc = grad_out.permute(0, 2, 3, 1).to(nhwc.dtype).contiguous()
        grad_x, grad_weight, grad_bias = ctx.extension.backward(grad_nhwc, nhwc, weight.float().contiguous(),
                                                         bias.float().contiguous(), mean, rstd, ctx.groups)
        return (grad_x.permute(0, 3, 1, 2), grad_weight.sum(0).to(weight.dtype), grad_bias.sum(0).to(bias.dtype),
                None, None)


def group_norm_gelu(x: torch.Tensor, norm: nn.GroupNorm) -> torch.Tensor:
    """``F.gelu(norm(x))`` for x (B, C, H, W); fused and channels-last in, channels-last out on CPU."""
    if norm.weight is None or not use_fused(x):
        return F.gelu(norm(x))
    return _GroupNormGelu.apply(x, norm.weight, norm.bias, norm.num_groups, norm.eps)


def main() -> None:
    """``python -m aquajepa.models.fused``: build the kernel now (setup.sh) and report the outcome."""
    if load(verbose=False) is None:
        raise SystemExit(f"fused kernel unavailable: {load_error() or DISABLE_ENV + '=0'}")
    print("aquajepa: fused GroupNorm+GELU CPU kernel ready")


if __name__ == "__main__":
    main()
