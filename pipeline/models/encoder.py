"""Encoder modes: which image loss a stage uses.

``clip``        real CLIP weights or a one-line :class:`~pipeline.errors.WeightsError`;
``lines``       no encoder (the weight-free line loss);
``auto``        ``clip`` if the weights load, else ``lines`` plus a warning recorded in metrics.json;
``clip-random`` randomly initialised networks of the exact architectures, for tests and timing only;
                labelled as such (``mode``, ``warning``, ``ClipEncoder.label``).

:func:`planned_mode` answers cheaply (a file check, nothing loaded) which mode a run will use, so the
cache keys of the optimisation stages hold the encoder actually used, not the requested ``auto``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch

from ..errors import ConfigError, WeightsError
from .clip import ClipEncoder, _arch, find_checkpoint, load_clip_encoder, random_clip_encoder
from .modes import MODES

__all__ = ["MODES", "EncoderChoice", "resolve_encoder", "planned_mode"]


@dataclass
class EncoderChoice:
    """What :func:`resolve_encoder` settled on.

    Attributes:
        encoder: the encoder, or None for the weight-free line loss.
        mode: ``'clip'``, ``'clip-random'`` or ``'lines'`` (the encoder actually used; record it).
        warning: a line for the run's metrics / log, or None.
    """

    encoder: "ClipEncoder | None"
    mode: str
    warning: str | None


def resolve_encoder(mode: str, model_name: str, *, weights_dir: str | os.PathLike | None = None,
                    device: str | torch.device = "cpu", seed: int = 0, half: bool = False,
                    res: int | None = None, download: bool | None = None) -> EncoderChoice:
    """Pick the encoder for an encoder ``mode`` (``clip | lines | auto | clip-random``).

    ``res`` (None or 0 = the model's own input size) and ``half`` go to :class:`ClipEncoder`;
    ``download`` (None = unless ``$WIR3D_OFFLINE``) to :func:`load_clip_encoder`.
    """
    if mode not in MODES:
        raise ConfigError(f"unknown encoder mode '{mode}' (choose one of {', '.join(MODES)})")
    if mode == "lines":
        return EncoderChoice(None, "lines", None)
    _arch(model_name)  # unknown model names fail in every CLIP mode
    if mode == "clip-random":
        enc = random_clip_encoder(model_name, seed=seed, device=device, half=half, res=res)
        return EncoderChoice(enc, "clip-random",
                             f"encoder 'clip-random': {model_name} has random weights; for tests and timing "
                             f"only, its results mean nothing")
    if mode == "clip":
        enc = load_clip_encoder(model_name, weights_dir=weights_dir, device=device, half=half, res=res,
                                download=download)
        return EncoderChoice(enc, "clip", None)
    try:  # auto
        enc = load_clip_encoder(model_name, weights_dir=weights_dir, device=device, half=half, res=res,
                                download=download)
    except WeightsError as e:
        return EncoderChoice(None, "lines", f"encoder 'auto' fell back to the weight-free line loss: {e}")
    return EncoderChoice(enc, "clip", None)



def planned_mode(mode: str, model_name: str, *, weights_dir: str | os.PathLike | None = None) -> str:
    """The mode :func:`resolve_encoder` will settle on, from a file check only: ``auto`` becomes
    ``clip`` when the checkpoint of ``model_name`` is on disk, else ``lines``."""
    if mode not in MODES:
        raise ConfigError(f"unknown encoder mode '{mode}' (choose one of {', '.join(MODES)})")
    if mode != "auto":
        return mode
    return "clip" if find_checkpoint(model_name, weights_dir) is not None else "lines"
