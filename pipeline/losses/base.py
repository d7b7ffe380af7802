"""The ``ImageLoss`` protocol every image loss implements; the optimiser knows nothing else of a loss::

    loss(ink: (B, 1, H, W), view_ids: LongTensor (B,), uv: (B, M, 2) | None) -> (scalar, dict[str, float])

A loss holds one target per training view. ``uses_points`` says whether it wants the projected curve
samples ``uv`` (pixels) besides the rendered ink.
"""

from __future__ import annotations

from typing import Protocol

import torch

__all__ = ["ImageLoss"]


class ImageLoss(Protocol):
    uses_points: bool

    def __call__(self, ink: torch.Tensor, view_ids: torch.Tensor,
                 uv: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, float]]: ...
