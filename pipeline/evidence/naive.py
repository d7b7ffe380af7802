"""The paper's naive-contours baseline (its Fig. 2): every view's visible contours lifted to 3D and aggregated,
no optimisation. The aggregated points are linked to their nearest neighbours into short straight segments so
the same renderer and metrics apply (a straight segment is a cubic Bézier with P1, P2 at thirds)."""

from __future__ import annotations

import numpy as np
import torch

from .stability import KIND_GEOMETRY

__all__ = ["contour_segments"]


def contour_segments(ev: dict, *, max_len: float = 0.02, neighbours: int = 2) -> tuple[torch.Tensor, int]:
    """Straight segments linking every geometry evidence point to its ``neighbours`` nearest points within
    ``max_len`` (normalised units), each pair once.

    Returns:
        (N, 4, 3) float32 segments and the number of aggregated points.
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(ev["points"], dtype=np.float64)[np.asarray(ev["kind"]) == KIND_GEOMETRY]
    if len(pts) < 2:
        return torch.zeros(0, 4, 3), int(len(pts))
    d, j = cKDTree(pts).query(pts, k=neighbours + 1)
    i = np.repeat(np.arange(len(pts)), neighbours)
    d, j = d[:, 1:].reshape(-1), j[:, 1:].reshape(-1)
    ok = np.isfinite(d) & (d <= max_len)
    a, b = np.minimum(i[ok], j[ok]), np.maximum(i[ok], j[ok])
    pairs = np.unique(np.stack([a, b], 1), axis=0)
    p0, p3 = pts[pairs[:, 0]], pts[pairs[:, 1]]
    seg = np.stack([p0, p0 + (p3 - p0) / 3.0, p0 + 2.0 * (p3 - p0) / 3.0, p3], axis=1)
    return torch.from_numpy(seg.astype(np.float32)), int(len(pts))
