"""Procedural meshes of boxes for the interior-removal tests (tests/mesh/test_interior.py, tests/render)."""

from __future__ import annotations

import numpy as np
import trimesh


def box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    return np.asarray(m.vertices) + (lo + hi) / 2, np.asarray(m.faces, dtype=np.int64)


def join(*parts) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenated (V, F) and the part index of every face."""
    vs, fs, part, n = [], [], [], 0
    for i, (V, F) in enumerate(parts):
        vs.append(V)
        fs.append(F + n)
        part.append(np.full(len(F), i))
        n += len(V)
    return np.concatenate(vs), np.concatenate(fs), np.concatenate(part)


def box_in_box():
    return join(box([-1, -1, -1], [1, 1, 1]), box([-0.4, -0.3, -0.2], [0.4, 0.3, 0.2]))


def chair():
    """A seat box and four leg boxes pushed 0.05 into it (the seat is 0.1 thick)."""
    parts = [box([-0.5, 0.45, -0.5], [0.5, 0.55, 0.5])]
    for x, z in [(-0.35, -0.35), (0.35, -0.35), (-0.35, 0.35), (0.35, 0.35)]:
        parts.append(box([x - 0.1, 0.0, z - 0.1], [x + 0.1, 0.5, z + 0.1]))
    return join(*parts)
