"""Which training views an iteration uses: stateless, seeded, each view once per epoch."""

from __future__ import annotations

import functools

import numpy as np
import torch

__all__ = ["view_schedule", "validation_views"]


def view_schedule(it: int, n_views: int, per_iter: int, seed: int) -> list[int]:
    """View indices used at iteration ``it``: a seeded permutation per epoch, consumed in order.

    Stateless (a function of the iteration number), so a resumed run sees the same views.
    """
    out = []
    for k in range(it * per_iter, (it + 1) * per_iter):
        epoch, pos = divmod(k, n_views)
        out.append(_epoch_order(n_views, int(seed), epoch)[pos])
    return out


@functools.lru_cache(maxsize=8)
def _epoch_order(n_views: int, seed: int, epoch: int) -> tuple[int, ...]:
    """The seeded view permutation of one epoch (computed once, not at every iteration)."""
    g = torch.Generator().manual_seed(seed * 1_000_003 + epoch)
    return tuple(torch.randperm(n_views, generator=g).tolist())


def validation_views(n_views: int, k: int) -> list[int]:
    """``k`` views spread evenly over the ``n_views`` (the fixed validation set)."""
    k = max(1, min(k, n_views))
    return sorted({int(round(x)) for x in np.linspace(0, n_views - 1, k)})
