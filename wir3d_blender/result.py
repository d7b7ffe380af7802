"""A wir3d result folder as the add-on reads it (plain Python: no bpy, no project imports, so it is testable
anywhere and runs in Blender's own Python).

``curves.json`` holds each curve's four control points in the pipeline's normalised frame and the
normalisation that maps them back to the mesh file's own coordinates::

    original = R.T @ (points * scale + center)      (R = "rotation", the identity when absent)

(the same formula as the project's ``pipeline.geometry.frame.Frame.to_original``; a test holds the two equal).
Each curve has a ``stage`` (1, 2 or "refine") and, on a mesh with an appearance, ``texture`` (a texture
stroke of stage II); :data:`KINDS` are the four stroke kinds with the viewer's colours (a test holds them
equal to the project's ``pipeline.export.context`` colours).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

__all__ = ["KINDS", "Curve", "read_result", "to_original", "stroke_kind", "ResultError"]

#: stroke kind -> (display name, colour): stage I, stage II, texture strokes, refine (drawing order)
KINDS: dict[str, tuple[str, str]] = {
    "stage-1": ("stage I", "#2f6fd6"),
    "stage-2": ("stage II", "#e4572e"),
    "texture": ("texture strokes", "#8e44ad"),
    "refine": ("refine", "#2ca02c"),
}


class ResultError(ValueError):
    """A folder that is not a readable wir3d result (the message says why)."""


@dataclass(frozen=True)
class Curve:
    """One stroke: ``points`` the four control points in the mesh file's coordinates, its index in
    ``curves.json``, its ``stage`` value and its stroke kind (a key of :data:`KINDS`)."""

    index: int
    points: tuple[tuple[float, float, float], ...]
    stage: object
    kind: str


def stroke_kind(curve: dict) -> str:
    """The stroke kind of a ``curves.json`` curve: ``texture`` for a texture stroke, else by its stage."""
    if curve.get("texture"):
        return "texture"
    stage = curve.get("stage", 1)
    if stage == "refine":
        return "refine"
    if stage in (1, 2):
        return f"stage-{stage}"
    raise ResultError(f"unknown curve stage {stage!r}")


def to_original(points, normalization: dict) -> list[tuple[float, float, float]]:
    """Normalised-frame points (a sequence of (x, y, z)) -> the mesh file's coordinates."""
    c = [float(x) for x in normalization["center"]]
    s = float(normalization["scale"])
    R = normalization.get("rotation")
    out = []
    for p in points:
        q = [float(p[k]) * s + c[k] for k in range(3)]
        if R is not None:  # R.T @ q
            q = [sum(float(R[r][k]) * q[r] for r in range(3)) for k in range(3)]
        out.append((q[0], q[1], q[2]))
    return out


def read_result(folder: str | Path) -> tuple[list[Curve], dict]:
    """The curves of a result folder (``curves.json``) in the mesh file's coordinates, and the document.

    Raises:
        ResultError: no ``curves.json``, or not a wir3d-curves document.
    """
    path = Path(folder) / "curves.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ResultError(f"no curves.json in {folder} (not a wir3d result folder)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ResultError(f"cannot read {path}: {e}") from None
    if not isinstance(doc, dict) or doc.get("format") != "wir3d-curves":
        raise ResultError(f"{path} is not a wir3d-curves file")
    try:
        norm = doc["normalization"]
        curves = [Curve(i, tuple(to_original(c["points"], norm)), c.get("stage", 1), stroke_kind(c))
                  for i, c in enumerate(doc["curves"])]
    except (KeyError, TypeError, IndexError, ValueError) as e:
        raise ResultError(f"{path}: malformed wir3d-curves document ({e})") from None
    if any(len(c.points) != 4 for c in curves):
        raise ResultError(f"{path}: a curve without four control points")
    return curves, doc
