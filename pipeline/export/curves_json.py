"""``curves.json``: the interchange format other tools read (curves in the normalised frame plus the
normalisation that maps them back to the original mesh coordinates)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from ..errors import InputError
from ..io.atomic import atomic_write_json

__all__ = ["FORMAT", "VERSION", "curves_document", "write_curves_json", "read_curves_json"]

FORMAT = "wir3d-curves"
VERSION = 1


def curves_document(stage_curves: Sequence[tuple[int, torch.Tensor]], center: Sequence[float], scale: float) -> dict:
    """The ``curves.json`` document.

    Args:
        stage_curves: pairs (stage number, (N, 4, 3) curves in the normalised frame).
        center, scale: the normalisation (original = points * scale + center).
    """
    items = []
    for stage, cv in stage_curves:
        for c in cv.detach().cpu().double().numpy():
            items.append({"points": [[float(x) for x in p] for p in c], "stage": int(stage)})
    return {"format": FORMAT, "version": VERSION, "frame": "normalized",
            "normalization": {"center": [float(x) for x in center], "scale": float(scale)}, "curves": items}


def write_curves_json(path: str | Path, doc: dict) -> None:
    atomic_write_json(path, doc)


def read_curves_json(path: str | Path) -> tuple[torch.Tensor, np.ndarray, dict]:
    """Read ``curves.json`` -> ((N, 4, 3) curves in the normalised frame, (N,) stage numbers, document)."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(f"curves file not found: {p}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"curves file {p} is not valid JSON: {e}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(f"{p} is not a {FORMAT} file")
    pts = np.asarray([c["points"] for c in doc["curves"]], dtype=np.float64).reshape(-1, 4, 3)
    stages = np.asarray([int(c.get("stage", 1)) for c in doc["curves"]], dtype=np.int64)
    return torch.from_numpy(pts).float(), stages, doc


def write_result(curves: torch.Tensor, stages: Sequence[int], center: Sequence[float], scale: float,
                 out_dir: Path) -> Path:
    """The exporter of ``curves.json``: curves grouped by stage number, with the normalisation."""
    stages = [int(s) for s in stages]
    groups = [(s, curves[[i for i, x in enumerate(stages) if x == s]]) for s in sorted(set(stages))]
    path = Path(out_dir) / "curves.json"
    write_curves_json(path, curves_document(groups, center, scale))
    return path
