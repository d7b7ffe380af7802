"""Area-uniform point samples on a triangle mesh (the one surface sampler of the project)."""

from __future__ import annotations

import numpy as np

from ..checks import check_shape

__all__ = ["sample_surface", "as_mesh_arrays"]


def as_mesh_arrays(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 vertices and (F, 3) int64 faces from arrays or tensors, checked.

    Raises:
        ValueError: wrong shapes, no faces, or face indices out of range.
    """
    v = np.asarray(vertices.detach().cpu().numpy() if hasattr(vertices, "detach") else vertices, dtype=np.float64)
    f = np.asarray(faces.detach().cpu().numpy() if hasattr(faces, "detach") else faces, dtype=np.int64)
    check_shape(v, ["V", "3"], "vertices", min_len=1)
    check_shape(f, ["F", "3"], "faces", min_len=1)
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError("face indices out of range")
    return v, f


def sample_surface(vertices, faces, n: int = 100_000, seed: int = 0) -> np.ndarray:
    """``n`` points uniformly distributed by area on the mesh: (n, 3) float64.

    Faces are drawn with probability proportional to their area, then a uniform point in the triangle
    with the square-root barycentric map. Deterministic for a given ``seed``.

    Raises:
        ValueError: bad shapes or zero total area.
    """
    v, f = as_mesh_arrays(vertices, faces)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    total = area.sum()
    if not (total > 0 and np.isfinite(total)):
        raise ValueError("mesh has zero total area")
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(area)
    idx = np.searchsorted(cdf, rng.random(int(n)) * cdf[-1], side="right")
    idx = np.minimum(idx, len(f) - 1)
    r1 = np.sqrt(rng.random(int(n)))[:, None]
    r2 = rng.random(int(n))[:, None]
    return (1.0 - r1) * a[idx] + r1 * (1.0 - r2) * b[idx] + r1 * r2 * c[idx]
