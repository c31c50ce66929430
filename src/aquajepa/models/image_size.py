"""The one rule for the image sizes the models accept (no torch import: preset validation uses it).

The encoders (``encoders.ConvEncoder``) run four stride-2 5x5 convolutions (padding 2), so each
halves a side rounding up: a W-pixel-wide image reaches the fourth convolution ``ceil(W / 8)``
pixels wide. Geometrically any size works (down to 1x1), but with bf16 autocast (the trainer's
default) PyTorch's CPU convolutions (oneDNN) return NaN or inf at random, forward or backward,
when a convolution's input is at most 2 pixels wide and taller than it is wide. Measured with
torch 2.13 on an AMX CPU, images filled at random after the allocator had been handed NaN-filled
buffers: 24x16, 32x16, 96x16 and 8x8 failed in most tries, 17x12 in some; every width >= 17 (ceil(W/8) >= 3)
passed at every height tried from 1 to 128, on both the fused and the PyTorch path. Hence:

- width >= 17 px, so the last convolution sees at least 3 columns;
- height >= 8 px, the collector's camera minimum (the models alone accept any height, since a
  wide input never shows the fault), so one rule fits every stage that reads ``data.image_size``.
"""

from __future__ import annotations

from collections.abc import Sequence

MIN_IMAGE_HEIGHT = 8   # px
MIN_IMAGE_WIDTH = 17   # px: ceil(17 / 8) = 3 columns reach the fourth stride-2 convolution


def image_size_problem(size: Sequence[int]) -> str | None:
    """Why ``size`` (H, W) in pixels is not an image size the models accept; None when it is."""
    if len(size) != 2:
        return f"image size must be (height, width), got {list(size)}"
    height, width = (int(v) for v in size)
    if height < MIN_IMAGE_HEIGHT or width < MIN_IMAGE_WIDTH:
        return (f"image size {height}x{width} is too small: the models need height >= {MIN_IMAGE_HEIGHT} and "
                f"width >= {MIN_IMAGE_WIDTH} px (narrower images give NaN losses in bf16 training on CPU)")
    return None


def check_image_size(size: Sequence[int]) -> tuple[int, int]:
    """``size`` as (H, W) ints; ``ValueError`` with :func:`image_size_problem`'s message otherwise."""
    problem = image_size_problem(size)
    if problem is not None:
        raise ValueError(problem)
    return int(size[0]), int(size[1])
