"""Batched iteration over window datasets, fast path for datasets that can gather a batch at once."""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any, Protocol, cast

import torch


class WindowSource(Protocol):
    """A window dataset (docs/interfaces.md): ``len`` windows, ``dataset[i]`` one window dict without
    the batch axis; optionally ``get_batch(indices)`` (one call per batch) and ``proprio_mean`` /
    ``proprio_std`` (15,). ``aquajepa.data.windows.WindowDataset`` and any torch Dataset of windows."""

    def __len__(self) -> int: ...

    def __getitem__(self, index: int, /) -> Mapping[str, Any]: ...


def num_batches(length: int, batch_size: int, drop_last: bool) -> int:
    """How many batches ``iterate_batches`` yields for ``length`` windows."""
    return length // batch_size if drop_last else -(-length // batch_size)


def iterate_batches(dataset: WindowSource, batch_size: int, shuffle: bool = False,
                    generator: torch.Generator | None = None, drop_last: bool = False,
                    num_workers: int = 0) -> Iterator[dict[str, torch.Tensor]]:
    """Yield window-batch dicts (B leading) covering ``dataset`` once.

    The order is a ``torch.randperm`` drawn from ``generator`` when ``shuffle`` (reproducible per
    seed). A dataset with ``get_batch(indices)`` (e.g. ``WindowDataset``) gathers each batch in one
    call instead of collating single items; otherwise a DataLoader over the same order is used.
    """
    length = len(dataset)
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    order = torch.randperm(length, generator=generator) if shuffle else torch.arange(length)
    count = num_batches(length, batch_size, drop_last)
    chunks = [order[i * batch_size:(i + 1) * batch_size] for i in range(count)]
    get_batch = getattr(dataset, "get_batch", None)
    if get_batch is not None:
        for chunk in chunks:
            yield get_batch(chunk.numpy())
        return
    loader = torch.utils.data.DataLoader(cast(torch.utils.data.Dataset, dataset), batch_sampler=[c.tolist() for c in chunks],
                                         num_workers=num_workers)
    yield from loader
