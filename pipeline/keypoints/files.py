"""Keypoint files: 3D points a user passes with ``--keypoints`` (they replace the detected keypoints).

Three forms, all in the mesh's ORIGINAL coordinates / indexing:

* a JSON list of ``[x, y, z]`` points;
* a JSON object ``{"vertices": [i, j, ...]}``: indices of the mesh file's vertices (the order of its
  ``v`` lines for OBJ, the file order for the other formats);
* a ``.npy`` array of shape (K, 3).

Anything else is an :class:`~pipeline.errors.InputError` with a one-line message naming the file.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

from ..errors import InputError
from ..geometry.frame import Frame

__all__ = ["load_keypoints", "read_keypoint_file", "mesh_file_vertices"]

_HINT = ("it must hold a JSON list of [x, y, z] points in the mesh's original coordinates, "
         "a JSON object {\"vertices\": [vertex ids]} or be a .npy array of shape (K, 3)")


def _npy(p: Path) -> np.ndarray:
    try:
        a = np.load(p, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise InputError(f"keypoint file {p} is not a readable .npy array: {e}") from None
    if a.ndim != 2 or a.shape[1] != 3 or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise InputError(f"keypoint file {p}: {_HINT}; the .npy array is {a.dtype} of shape {a.shape}")
    a = a.astype(np.float64)
    bad = np.nonzero(~np.isfinite(a).all(axis=1))[0]
    if len(bad):
        raise InputError(f"keypoint file {p}: entry {int(bad[0])} is not finite: {a[bad[0]].tolist()}")
    return a


def _ids(p: Path, data: dict) -> np.ndarray:
    ids = data["vertices"]
    if not isinstance(ids, list):
        raise InputError(f"keypoint file {p}: \"vertices\" must be a list of vertex ids, got a JSON {type(ids).__name__}")
    for i, v in enumerate(ids):
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise InputError(f"keypoint file {p}: vertex id {i} is {json.dumps(v)[:40]}, not a non-negative integer")
    return np.asarray(ids, dtype=np.int64)


def read_keypoint_file(path: str | Path) -> tuple[np.ndarray | None, np.ndarray | None]:
    """``(points (K, 3) float64 | None, vertex ids (K,) int64 | None)`` of a keypoint file, validated.

    Raises:
        InputError: missing / unreadable file, invalid JSON, wrong shape, non-numeric or non-finite.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"keypoint file not found: {p}")
    if p.suffix.lower() == ".npy":
        return _npy(p), None
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read keypoint file {p}: {e}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"keypoint file {p} is not valid JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
    if isinstance(data, dict) and "vertices" in data:
        return None, _ids(p, data)
    if not isinstance(data, list):
        kind = "object without \"vertices\"" if isinstance(data, dict) else type(data).__name__
        raise InputError(f"keypoint file {p}: {_HINT}, got a JSON {kind}")
    for i, q in enumerate(data):
        if not (isinstance(q, list) and len(q) == 3
                and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in q)):
            raise InputError(f"keypoint file {p}: {_HINT}; entry {i} is {json.dumps(q)[:60]}")
        if not all(math.isfinite(c) for c in q):
            raise InputError(f"keypoint file {p}: entry {i} is not finite: {json.dumps(q)[:60]}")
    return np.asarray(data, dtype=np.float64).reshape(-1, 3), None


def mesh_file_vertices(mesh: str | Path) -> np.ndarray:
    """The vertex positions of a mesh file in file order (OBJ: its ``v`` lines), (V, 3) float64."""
    p = Path(mesh)
    if p.suffix.lower() == ".obj":
        rows = [ln.split()[1:4] for ln in p.read_text(errors="replace").splitlines() if ln.startswith("v ")]
        return np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    import trimesh

    return np.asarray(trimesh.load(p, process=False, force="mesh").vertices, dtype=np.float64)


def load_keypoints(path: str | Path, frame: Frame, *, mesh: str | Path | None = None) -> torch.Tensor:
    """3D keypoints from a keypoint file (see the module docstring), in the normalised frame.

    Args:
        path: the keypoint file.
        frame: the mesh normalisation (:class:`pipeline.geometry.frame.Frame`: the file's up axis
            rotated to +Y, then centre and scale).
        mesh: the user's mesh file, to resolve ``{"vertices": [ids]}``. Without it such a file is only
            validated and its points are NaN.

    Returns:
        (K, 3) float32 ``frame.to_normalized(p)`` (K may be 0 for an empty list).

    Raises:
        InputError: an unusable file, or a vertex id the mesh does not have.
    """
    pts, ids = read_keypoint_file(path)
    if ids is not None:
        if mesh is None:
            return torch.full((len(ids), 3), float("nan"))
        verts = mesh_file_vertices(mesh)
        if len(ids) and int(ids.max()) >= len(verts):
            raise InputError(f"keypoint file {path}: vertex id {int(ids.max())} is out of range: "
                             f"{Path(mesh).name} has {len(verts)} vertices")
        pts = verts[ids]
    return torch.from_numpy(frame.to_normalized(pts)).to(torch.float32)
