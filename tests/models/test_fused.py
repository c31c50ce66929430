"""The fused GroupNorm+GELU CPU kernel: same math as PyTorch's ops, deterministic, with a fallback."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from aquajepa.models import fused
from aquajepa.models.encoders import ConvEncoder, channels_last

pytestmark = pytest.mark.skipif(not fused.enabled(), reason=f"{fused.DISABLE_ENV}=0")


def _norm(channels: int, groups: int, seed: int = 0) -> nn.GroupNorm:
    torch.manual_seed(seed)
    norm = nn.GroupNorm(groups, channels)
    with torch.no_grad():
        norm.weight.uniform_(0.5, 1.5)
        norm.bias.uniform_(-0.5, 0.5)
    return norm


def _input(shape, dtype, seed=1) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    x = torch.randn(*shape, generator=generator) * 2.0 + 0.7  # a non-zero mean exercises the centring
    return x.to(dtype).contiguous(memory_format=torch.channels_last).requires_grad_()


def _fused_and_reference(x: torch.Tensor, norm: nn.GroupNorm):
    y = fused.group_norm_gelu(x, norm)
    grad_y = torch.randn(y.shape, generator=torch.Generator().manual_seed(2)).to(y.dtype)
    grads = torch.autograd.grad(y, (x, norm.weight, norm.bias), grad_y)
    x_ref = x.detach().float().requires_grad_()
    y_ref = F.gelu(norm(x_ref))
    grads_ref = torch.autograd.grad(y_ref, (x_ref, norm.weight, norm.bias), grad_y.float())
    return (y, *grads), (y_ref, *grads_ref)


def _relative_error(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a.detach().float() - b.detach()).abs().max() / b.detach().abs().max())


def test_kernel_builds_here():
    assert fused.load() is not None, f"the fused kernel did not build: {fused.load_error()}"


@pytest.mark.parametrize("shape,groups", [((3, 32, 7, 5), 8), ((2, 64, 6, 4), 8), ((1, 96, 3, 4), 8),
                                          ((2, 24, 5, 3), 4)])  # 24 channels: the run-time channel path
def test_float32_matches_pytorch_forward_and_backward(shape, groups):
    outputs, references = _fused_and_reference(_input(shape, torch.float32), _norm(shape[1], groups))
    for name, got, want in zip(("y", "grad_x", "grad_weight", "grad_bias"), outputs, references, strict=True):
        assert got.shape == want.shape
        assert _relative_error(got, want) < 5e-6, name


def test_bfloat16_matches_pytorch_to_bf16_precision():
    x = _input((4, 32, 12, 16), torch.bfloat16)
    outputs, references = _fused_and_reference(x, _norm(32, 8))
    assert outputs[0].dtype == torch.bfloat16 and outputs[1].dtype == torch.bfloat16
    assert outputs[2].dtype == torch.float32  # parameter gradients keep the parameters' dtype
    assert _relative_error(outputs[0], references[0]) < 8e-3
    assert _relative_error(outputs[1], references[1]) < 8e-3
    assert _relative_error(outputs[2], references[2]) < 1e-4  # float32 sums of bf16 products
    assert _relative_error(outputs[3], references[3]) < 1e-4


def test_output_stays_channels_last():
    y = fused.group_norm_gelu(_input((2, 32, 6, 8), torch.bfloat16), _norm(32, 8))
    assert y.is_contiguous(memory_format=torch.channels_last)


def test_bitwise_identical_for_any_thread_count():
    x, norm = _input((6, 64, 10, 12), torch.bfloat16), _norm(64, 8)
    threads = torch.get_num_threads()
    results = []
    try:
        for count in (1, 2, 1):
            torch.set_num_threads(count)
            outputs, _ = _fused_and_reference(x, norm)
            results.append(outputs)
    finally:
        torch.set_num_threads(threads)
    for other in results[1:]:
        for a, b in zip(results[0], other, strict=True):
            assert torch.equal(a, b)


def test_nan_input_gives_nan_output_for_that_sample_only():
    x = _input((3, 32, 4, 4), torch.bfloat16).detach()
    x[1, 5, 2, 2] = float("nan")
    y = fused.group_norm_gelu(x, _norm(32, 8))
    assert torch.isnan(y[1]).any()
    assert torch.isfinite(y[0]).all() and torch.isfinite(y[2]).all()


@pytest.mark.parametrize("in_channels", [3, 1])
@pytest.mark.parametrize("amp", [False, True])
def test_encoder_fused_path_matches_pytorch_path(in_channels, amp):
    torch.manual_seed(0)
    encoder = ConvEncoder(in_channels)
    images = torch.rand(3, in_channels, 24, 32, generator=torch.Generator().manual_seed(3))

    def run():
        encoder.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=amp):
            out = encoder(images)
        out.float().square().sum().backward()
        return out.detach().float(), encoder.blocks[0].weight.grad.clone()

    out_fused, grad_fused = run()
    with fused.disabled():
        assert not fused.use_fused(images)
        out_ref, grad_ref = run()
    tolerance = 3e-2 if amp else 1e-5
    assert _relative_error(out_fused, out_ref) < tolerance
    assert _relative_error(grad_fused, grad_ref) < tolerance


def test_channels_last_single_channel_view_shares_memory():
    images = torch.rand(2, 1, 6, 8)
    view = channels_last(images)
    assert view.data_ptr() == images.data_ptr() and torch.equal(view, images)
    assert view.stride() == (48, 1, 8, 1)


def test_environment_switch_disables_the_kernel(monkeypatch):
    monkeypatch.setenv(fused.DISABLE_ENV, "0")
    assert not fused.enabled() and fused.load() is None
    assert not fused.use_fused(torch.zeros(1, 32, 2, 2))


def test_build_failure_warns_and_falls_back(monkeypatch, tmp_path):
    monkeypatch.setattr(fused, "_loaded", False)
    monkeypatch.setattr(fused, "_extension", None)
    monkeypatch.setattr(fused, "_load_error", None)
    missing = tmp_path / "missing.cpp"
    missing.write_text("this is not C++\n")
    monkeypatch.setattr(fused, "_SOURCE", missing)
    with pytest.warns(RuntimeWarning, match="could not be built"):
        assert fused.load() is None
    assert fused.load_error()
    x, norm = _input((2, 32, 4, 4), torch.float32).detach(), _norm(32, 8)
    assert torch.allclose(fused.group_norm_gelu(x, norm), F.gelu(norm(x)))
