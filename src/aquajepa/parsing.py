"""Parsers of command-line values shared by the stages' commands (bottom layer: imports no stage)."""

from __future__ import annotations


def parse_image_size(text: str, minimum: int = 1) -> tuple[int, int]:
    """``"HxW"`` (e.g. ``"96x128"``) -> (H, W), both >= ``minimum`` pixels; ValueError otherwise."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"image size {text!r} must look like HxW, e.g. 96x128") from None
    if h < minimum or w < minimum:
        raise ValueError(f"image size {text!r} must be at least {minimum}x{minimum}" if minimum > 1
                         else f"image size {text!r} must be positive")
    return h, w


def parse_seeds(text: str) -> tuple[int, ...]:
    """``"11,22,33"`` -> (11, 22, 33); ValueError for anything else or duplicates."""
    try:
        seeds = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise ValueError(f"seeds {text!r} must be comma-separated integers, e.g. 11,22,33") from None
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds {text!r} repeat a seed")
    return seeds
