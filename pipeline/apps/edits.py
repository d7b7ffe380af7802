"""Edit files of the deformation: which curve handles move where (original mesh coordinates).

An edit file is a JSON list; each entry is one of::

    {"curve": 3, "control_point": 1, "position": [x, y, z]}   # move control point 1 (of 0..3) of curve 3
    {"curve": 5, "matrix": [[...], [...], [...], [0, 0, 0, 1]]} # apply a 4x4 affine transform to curve 5

Entries apply in order (a later entry sees the curves as the earlier ones left them). Curve indices
are positions in the result's ``curves.json``. A bad file raises :class:`~pipeline.errors.InputError`
naming the entry and what is wrong.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..checks import check_shape
from ..errors import InputError
from ..geometry.frame import Frame

__all__ = ["Edit", "parse_edits", "load_edits", "apply_edits"]


@dataclass(frozen=True)
class Edit:
    """One edit: ``position`` (3,) of ``control_point`` of ``curve``, or an affine ``matrix`` (4, 4) of ``curve``
    (original mesh coordinates)."""

    curve: int
    control_point: int | None = None
    position: tuple[float, float, float] | None = None
    matrix: tuple[tuple[float, ...], ...] | None = None

    def to_json(self) -> dict:
        if self.matrix is not None:
            return {"curve": self.curve, "matrix": [list(r) for r in self.matrix]}
        return {"curve": self.curve, "control_point": self.control_point, "position": list(self.position or ())}


def _number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _index(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def parse_edits(data: Any, n_curves: int, source: str = "edit file") -> list[Edit]:
    """Validate the decoded JSON of an edit file against a result with ``n_curves`` curves.

    Raises:
        InputError: not a list, an entry of the wrong form, an index out of range, a non-finite number,
            or a matrix that is not affine (last row other than 0 0 0 1).
    """
    form = ('a JSON list of {"curve", "control_point", "position"} or {"curve", "matrix"} entries '
            "(original mesh coordinates)")
    if not isinstance(data, list):
        raise InputError(f"{source}: expected {form}, got a JSON {type(data).__name__}")
    out: list[Edit] = []
    for i, e in enumerate(data):
        where = f"{source}: entry {i}"
        if not isinstance(e, dict):
            raise InputError(f"{where} is {json.dumps(e)[:60]}; expected an object, {form}")
        unknown = sorted(set(e) - {"curve", "control_point", "position", "matrix"})
        if unknown:
            raise InputError(f"{where} has unknown key(s) {', '.join(unknown)}; expected {form}")
        c = e.get("curve")
        if not _index(c) or not 0 <= c < n_curves:
            raise InputError(f"{where}: curve must be an integer in 0..{n_curves - 1} "
                             f"(the result has {n_curves} curves), got {json.dumps(c)}")
        has_m, has_p = "matrix" in e, ("position" in e or "control_point" in e)
        if has_m == has_p:
            raise InputError(f"{where} must have either a matrix or a control_point with a position")
        if has_m:
            m = e["matrix"]
            ok = isinstance(m, list) and len(m) == 4 and all(
                isinstance(r, list) and len(r) == 4 and all(_number(x) for x in r) for r in m)
            if not ok:
                raise InputError(f"{where}: matrix must be 4 rows of 4 finite numbers")
            if any(abs(m[3][j] - (1.0 if j == 3 else 0.0)) > 1e-9 for j in range(4)):
                raise InputError(f"{where}: matrix must be affine (last row 0 0 0 1), got {m[3]}")
            out.append(Edit(curve=c, matrix=tuple(tuple(float(x) for x in r) for r in m)))
            continue
        k, p = e.get("control_point"), e.get("position")
        if not _index(k) or not 0 <= k <= 3:
            raise InputError(f"{where}: control_point must be 0, 1, 2 or 3, got {json.dumps(k)}")
        if not (isinstance(p, list) and len(p) == 3 and all(_number(x) for x in p)):
            raise InputError(f"{where}: position must be [x, y, z] (finite numbers), got {json.dumps(p)[:60]}")
        out.append(Edit(curve=c, control_point=k, position=tuple(float(x) for x in p)))
    return out


def load_edits(path: str | Path, n_curves: int) -> list[Edit]:
    """Read and validate an edit file (see :func:`parse_edits`)."""
    p = Path(path).expanduser()
    if not p.is_file():
        raise InputError(f"edit file not found: {p}" if not p.exists() else f"edit path is not a file: {p}")
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read edit file {p}: {e}") from None
    except json.JSONDecodeError as e:
        raise InputError(f"edit file {p} is not valid JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
    return parse_edits(data, n_curves, source=f"edit file {p}")


def apply_edits(curves: np.ndarray, edits: Sequence[Edit], frame: Frame) -> np.ndarray:
    """The curves after ``edits``.

    Args:
        curves: (N, 4, 3) normalised frame.
        edits: validated edits (original mesh coordinates).
        frame: the normalisation of the result (:class:`~pipeline.geometry.frame.Frame`).

    Returns:
        (N, 4, 3) float64, normalised frame.
    """
    check_shape(curves, ["N", "4", "3"], "curves")
    out = np.array(curves, dtype=np.float64)
    for e in edits:
        if e.matrix is not None:
            M = np.asarray(e.matrix, dtype=np.float64)
            orig = frame.to_original(out[e.curve])
            out[e.curve] = frame.to_normalized(orig @ M[:3, :3].T + M[:3, 3])
        else:
            out[e.curve, e.control_point] = frame.to_normalized(np.asarray(e.position, dtype=np.float64))
    return out
