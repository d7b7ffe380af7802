"""Keypoint files: 3D points a user passes with ``--keypoints`` (localized loss of stage II)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from ..errors import InputError

__all__ = ["load_keypoints"]


def load_keypoints(path: str | Path, center: Sequence[float], scale: float) -> torch.Tensor:
    """3D keypoints from a JSON file, in the normalised frame.

    Args:
        path: JSON file holding a list of ``[x, y, z]`` in the ORIGINAL mesh coordinates.
        center, scale: the mesh normalisation (:func:`pipeline.geometry.cameras.normalization`).

    Returns:
        (K, 3) float32 ``(p - center) / scale`` (K may be 0 for an empty list).

    Raises:
        InputError: missing / unreadable file, invalid JSON, wrong shape, non-numeric or non-finite.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"keypoint file not found: {p}")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read keypoint file {p}: {e}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"keypoint file {p} is not valid JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
    hint = "it must hold a JSON list of [x, y, z] points in the mesh's original coordinates"
    if not isinstance(data, list):
        raise InputError(f"keypoint file {p}: {hint}, got a JSON {type(data).__name__}")
    for i, q in enumerate(data):
        if not (isinstance(q, list) and len(q) == 3
                and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in q)):
            raise InputError(f"keypoint file {p}: {hint}; entry {i} is {json.dumps(q)[:60]}")
        if not all(math.isfinite(c) for c in q):
            raise InputError(f"keypoint file {p}: entry {i} is not finite: {json.dumps(q)[:60]}")
    pts = np.asarray(data, dtype=np.float64).reshape(-1, 3)
    c = np.asarray(center, dtype=np.float64).reshape(3)
    s = float(scale)
    if not (math.isfinite(s) and s > 0):
        raise ValueError(f"scale must be a positive number, got {scale}")
    return torch.from_numpy((pts - c) / s).to(torch.float32)

