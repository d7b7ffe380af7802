"""The map between a mesh file's own coordinates and the pipeline's normalised frame (y-up, unit sphere).

A file is read in its own axes; ``mesh.up`` names the file's up axis and :func:`up_rotation` gives the
proper rotation ``R`` (det +1, a signed permutation) that turns that axis into +Y. CleanMesh rotates the
file's vertices by ``R`` first, then centres and scales them (bbox centre and largest vertex norm of the
*rotated* vertices, :func:`pipeline.geometry.cameras.normalization`)::

    normalised = (R @ original - center) / scale
    original   = R.T @ (normalised * scale + center)

so ``center`` is in the rotated (y-up) axes. For ``up = y`` the rotation is the identity and is never
applied (``Frame.rotation is None``): the arithmetic is exactly that of ``normalised * scale + center``.
:class:`Frame` is the one implementation of both directions; the exporters, the applications and the
keypoint files all map through it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = ["UP_AXES", "up_rotation", "Frame"]

#: the values of ``mesh.up`` / ``--up``
UP_AXES: tuple[str, ...] = ("x", "y", "z", "-x", "-y", "-z")

# rows of R: normalised (x, y, z) in terms of the file's (x, y, z); each maps its axis to +Y
_ROTATIONS: dict[str, tuple[tuple[int, int, int], ...]] = {
    "x": ((0, -1, 0), (1, 0, 0), (0, 0, 1)),    # (x, y, z) -> (-y, x, z): 90 deg about z
    "-x": ((0, 1, 0), (-1, 0, 0), (0, 0, 1)),   # (x, y, z) -> (y, -x, z): -90 deg about z
    "z": ((1, 0, 0), (0, 0, 1), (0, -1, 0)),    # (x, y, z) -> (x, z, -y): the usual Z-up -> Y-up, -90 deg about x
    "-z": ((1, 0, 0), (0, 0, -1), (0, 1, 0)),   # (x, y, z) -> (x, -z, y): 90 deg about x
    "-y": ((1, 0, 0), (0, -1, 0), (0, 0, -1)),  # (x, y, z) -> (x, -y, -z): 180 deg about x
}


def up_rotation(up: str) -> np.ndarray | None:
    """The (3, 3) float64 proper rotation that maps the file axis ``up`` to +Y; None for ``"y"`` (identity).

    Raises:
        ValueError: ``up`` is not one of :data:`UP_AXES`.
    """
    if up not in UP_AXES:
        raise ValueError(f"up axis must be one of {', '.join(UP_AXES)}, got {up!r}")
    if up == "y":
        return None
    return np.asarray(_ROTATIONS[up], dtype=np.float64)


def _rotation_matrix(value: Any) -> np.ndarray | None:
    if value is None:
        return None
    r = np.asarray(value, dtype=np.float64)
    if r.shape != (3, 3) or not np.isfinite(r).all() or not np.allclose(r @ r.T, np.eye(3), atol=1e-9) \
            or not math.isclose(float(np.linalg.det(r)), 1.0, abs_tol=1e-9):
        raise ValueError("rotation must be a proper 3x3 rotation matrix (orthonormal, det +1)")
    return r


@dataclass(frozen=True, eq=False)
class Frame:
    """The normalisation of one mesh: ``normalised = (R original - center) / scale``.

    Attributes:
        center: (3,) bbox centre of the rotated vertices.
        scale: their largest distance from ``center``.
        rotation: (3, 3) ``R``, file axes -> y-up axes; None = identity (a y-up file).
    """

    center: np.ndarray
    scale: float
    rotation: np.ndarray | None = None

    def __post_init__(self) -> None:
        c = np.asarray(self.center, dtype=np.float64).reshape(3)
        s = float(self.scale)
        if not (math.isfinite(s) and s > 0) or not np.isfinite(c).all():
            raise ValueError(f"normalisation needs a finite center and a positive scale, got {self.center}, "
                             f"{self.scale}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "scale", s)
        object.__setattr__(self, "rotation", _rotation_matrix(self.rotation))

    @classmethod
    def for_up(cls, center: Sequence[float], scale: float, up: str = "y") -> "Frame":
        """The frame of a file whose up axis is ``up`` (see :func:`up_rotation`)."""
        return cls(np.asarray(center, dtype=np.float64), scale, up_rotation(up))

    @classmethod
    def from_dict(cls, norm: Mapping[str, Any]) -> "Frame":
        """From a ``normalization`` block (``curves.json``, ``mesh_meta.json``): ``center``, ``scale`` and,
        when the file was not y-up, ``rotation`` (3 rows of 3).

        Raises:
            ValueError, KeyError, TypeError: a malformed block.
        """
        return cls(np.asarray([float(x) for x in norm["center"]], dtype=np.float64), float(norm["scale"]),
                   norm.get("rotation"))

    def as_dict(self) -> dict:
        """The ``normalization`` block: ``center``, ``scale`` and ``rotation`` (only when not the identity)."""
        d: dict = {"center": [float(x) for x in self.center], "scale": float(self.scale)}
        if self.rotation is not None:
            d["rotation"] = [[float(x) for x in row] for row in self.rotation]
        return d

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) ``R`` (the identity for a y-up file)."""
        return np.eye(3) if self.rotation is None else self.rotation.copy()

    def rotate(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) file-axis vectors -> y-up axes (``R p``); no scaling, no centring."""
        p = np.asarray(points, dtype=np.float64)
        return p if self.rotation is None else p @ self.rotation.T

    def unrotate(self, points: np.ndarray) -> np.ndarray:
        """(..., 3) y-up-axis vectors -> the file's axes (``R.T p``)."""
        p = np.asarray(points, dtype=np.float64)
        return p if self.rotation is None else p @ self.rotation

    def to_original(self, points: Any) -> np.ndarray:
        """(..., 3) normalised points (numpy or torch) -> float64 file coordinates."""
        if hasattr(points, "detach"):
            points = points.detach().cpu().double().numpy()
        p = np.asarray(points, dtype=np.float64)
        return self.unrotate(p * self.scale + self.center)

    def to_normalized(self, points: Any) -> np.ndarray:
        """(..., 3) file coordinates -> float64 normalised points (the inverse of :meth:`to_original`)."""
        return (self.rotate(np.asarray(points, dtype=np.float64)) - self.center) / self.scale
