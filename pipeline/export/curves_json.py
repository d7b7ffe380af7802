"""``curves.json``: the interchange format other tools read (curves in the normalised frame plus the
normalisation that maps them back to the original mesh coordinates).

Document::

    {"format": "wir3d-curves", "version": 1, "frame": "normalized",
     "normalization": {"center": [x, y, z], "scale": s,
                       "rotation": [[...] x 3]},               # only when the file's up axis was not +Y
     "curves": [{"points": [[x, y, z] x 4], "stage": 1 | 2 | "refine", ...}, ...],
     ...}                                                      # e.g. "keypoints" of a refinement

The file's own coordinates of a point ``p``: ``original = R.T @ (p * scale + center)``, where ``R`` is
``rotation`` (the proper rotation that turned the file's up axis, ``mesh.up`` / ``--up``, into +Y;
the identity when absent, so for a y-up file ``original = p * scale + center``);
:class:`pipeline.geometry.frame.Frame` implements it both ways.

Inside the pipeline a curve's stage is a number (:data:`STAGE_REFINE` = 3 stands for ``"refine"``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch
from ..errors import InputError
from ..geometry.frame import Frame
from ..io.atomic import atomic_write_json

__all__ = ["FORMAT", "VERSION", "STAGE_REFINE", "STAGE_LABELS", "stage_label", "stage_number",
           "file_order", "curves_document", "write_curves_json", "read_curves_json", "write_result"]

FORMAT = "wir3d-curves"
VERSION = 1
#: the stage number of the curves added by keypoint refinement (``"stage": "refine"`` in the file)
STAGE_REFINE = 3
#: stage number -> its value in the file
STAGE_LABELS: dict[int, int | str] = {1: 1, 2: 2, STAGE_REFINE: "refine"}


def stage_label(stage: int) -> int | str:
    """The file value of a stage number (1, 2 or ``"refine"``)."""
    return STAGE_LABELS.get(int(stage), int(stage))


def stage_number(label: Any) -> int:
    """The stage number of a file value (1, 2, ``"refine"``); raises ``ValueError`` for anything else."""
    if label == "refine":
        return STAGE_REFINE
    if isinstance(label, bool) or not isinstance(label, (int, float)) or int(label) != label:
        raise ValueError(f"unknown curve stage {label!r}")
    return int(label)


def file_order(stages: Sequence[int]) -> list[int]:
    """The order of the curves in ``curves.json``: grouped by stage number (ascending), in their own order
    within a stage; element ``k`` is the index (into ``stages``) of the file's ``k``-th curve."""
    stages = [int(s) for s in stages]
    return sorted(range(len(stages)), key=lambda i: stages[i])


def curves_document(stage_curves: Sequence[tuple[int, torch.Tensor]], frame: Frame, *, extra: dict | None = None,
                    curve_extra: Sequence[dict] | None = None) -> dict:
    """The ``curves.json`` document.

    Args:
        stage_curves: pairs (stage number, (N, 4, 3) curves in the normalised frame).
        frame: the normalisation (original = R.T (points * scale + center), :class:`Frame`).
        extra: more top-level fields (e.g. ``"keypoints"``); they may not replace the standard ones.
        curve_extra: one dict of more fields per curve, in document order (e.g. ``{"keypoint": 0}``).
    """
    items = []
    for stage, cv in stage_curves:
        for c in cv.detach().cpu().double().numpy():
            items.append({"points": [[float(x) for x in p] for p in c], "stage": stage_label(stage)})
    if curve_extra is not None:
        if len(curve_extra) != len(items):
            raise ValueError(f"curve_extra has {len(curve_extra)} entries for {len(items)} curves")
        for item, more in zip(items, curve_extra):
            item.update({k: v for k, v in more.items() if k not in ("points", "stage")})
    doc = {"format": FORMAT, "version": VERSION, "frame": "normalized",
           "normalization": frame.as_dict(), "curves": items}
    for k, v in (extra or {}).items():
        if k in doc:
            raise ValueError(f"extra field '{k}' would replace a standard field of curves.json")
        doc[k] = v
    return doc


def write_curves_json(path: str | Path, doc: dict) -> None:
    atomic_write_json(path, doc)


def read_curves_json(path: str | Path) -> tuple[torch.Tensor, np.ndarray, dict]:
    """Read ``curves.json`` -> ((N, 4, 3) curves in the normalised frame, (N,) stage numbers, document).

    Raises:
        InputError: missing, not JSON, not a wir3d-curves document, or malformed curves / normalisation.
    """
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise InputError(f"curves file not found: {p}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"curves file {p} is not valid JSON: {e}") from None
    except OSError as e:
        raise InputError(f"cannot read curves file {p}: {e}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise InputError(f"{p} is not a {FORMAT} file")
    try:
        pts = np.asarray([c["points"] for c in doc["curves"]], dtype=np.float64).reshape(-1, 4, 3)
        stages = np.asarray([stage_number(c.get("stage", 1)) for c in doc["curves"]], dtype=np.int64)
        norm = doc["normalization"]
        center = [float(x) for x in norm["center"]]
        scale = float(norm["scale"])
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"{p}: malformed {FORMAT} document ({e})") from None
    if len(center) != 3 or not (math.isfinite(scale) and scale > 0) or not np.isfinite(pts).all():
        raise InputError(f"{p}: malformed {FORMAT} document (normalization or points not finite)")
    try:
        Frame.from_dict(norm)
    except (TypeError, ValueError) as e:
        raise InputError(f"{p}: malformed {FORMAT} document (normalization: {e})") from None
    return torch.from_numpy(pts).float(), stages, doc


def write_result(curves: torch.Tensor, stages: Sequence[int], frame: Frame, out_dir: Path, context: Any = None) -> Path:
    """The exporter of ``curves.json``: curves grouped by stage number, with the normalisation.

    ``context`` (:class:`pipeline.export.context.ExportContext`) may add top-level fields
    (``doc_extra``) and per-curve fields (``curve_extra``, in the order of ``curves``).
    """
    stages = [int(s) for s in stages]
    order = file_order(stages)
    groups = [(s, curves[[i for i, x in enumerate(stages) if x == s]]) for s in sorted(set(stages))]
    extra = getattr(context, "doc_extra", None) or None
    per_curve = getattr(context, "curve_extra", None)
    if per_curve is not None:
        per_curve = [per_curve[i] for i in order]
    path = Path(out_dir) / "curves.json"
    write_curves_json(path, curves_document(groups, frame, extra=extra, curve_extra=per_curve))
    return path
