"""Checkpoints of an optimisation stage: the whole state, written atomically, read back tolerantly."""

from __future__ import annotations

from pathlib import Path

import torch

from ..io.atomic import atomic_open

__all__ = ["CKPT_VERSION", "save_checkpoint", "load_checkpoint"]

CKPT_VERSION = 1


def save_checkpoint(path: Path, state: dict) -> None:
    """Write ``state`` (tensors, generator states, lists) to ``path`` atomically."""
    with atomic_open(path, "wb") as f:
        torch.save(state, f)


def load_checkpoint(path: Path) -> dict | None:
    """The saved state, or None when the file is unreadable (a corrupt checkpoint is ignored, not fatal)."""
    try:
        return torch.load(path, weights_only=False)
    except Exception:
        return None
