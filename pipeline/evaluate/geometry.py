"""3D metrics of metrics.md in the normalised frame.

* :func:`coverage` - mean over 100k area-uniform surface samples (seed 0) of the *squared* distance to
  the nearest curve sample (pytorch3d ``chamfer_distance`` convention, surface -> curves).
* :func:`precision` - mean unsigned distance of the curve samples (200 per curve) to the surface (exact
  point-triangle distance, open3d ``RaycastingScene``).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from ..checks import check_shape
from ..geometry.curves import evaluate
from ..geometry.distance import raycasting_scene
from ..geometry.sampling import sample_surface

__all__ = ["sample_curves", "coverage", "coverage_rms", "precision", "curve_metrics"]


def sample_curves(curves, n_per_curve: int = 200) -> np.ndarray:
    """``n_per_curve`` points per curve (N, 4, 3), uniform in t on [0, 1], ends included: (N * n, 3) float64."""
    c = torch.as_tensor(np.asarray(curves.detach().cpu().numpy() if hasattr(curves, "detach") else curves,
                                   dtype=np.float64))
    check_shape(c, ["N", "4", "3"], "curves", min_len=1)
    if int(n_per_curve) < 2:
        raise ValueError(f"n_per_curve must be >= 2, got {n_per_curve}")
    return evaluate(c, int(n_per_curve)).reshape(-1, 3).numpy()


def coverage(vertices, faces, curves, *, n_surface: int = 100_000, n_per_curve: int = 400,
             seed: int = 0) -> float:
    """Mean squared distance from area-uniform surface samples to the nearest curve sample (lower is better).

    ``n_per_curve`` = 400 (>= the 200 that metrics.md requires) keeps the value within 1% of the dense
    limit for typical curve lengths.
    """
    from scipy.spatial import cKDTree

    surf = sample_surface(vertices, faces, n_surface, seed)
    pts = sample_curves(curves, n_per_curve)
    d, _ = cKDTree(pts).query(surf, k=1, workers=-1)
    return float(np.mean(d * d))


def coverage_rms(cov: float) -> float:
    """``sqrt(coverage)``, the readable form metrics.md also asks for."""
    return float(math.sqrt(cov)) if cov is not None and np.isfinite(cov) else float("nan")


def precision(vertices, faces, curves, *, n_per_curve: int = 200) -> float:
    """Mean unsigned distance of curve samples (uniform in t) to the mesh surface (lower is better)."""
    import open3d as o3d

    pts = sample_curves(curves, n_per_curve)
    scene = raycasting_scene(vertices, faces)
    d = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    return float(np.mean(d.astype(np.float64)))


def curve_metrics(vertices, faces, curves) -> dict[str, float]:
    """The 3D metrics of metrics.md with their binding parameters, as one dict."""
    cov = coverage(vertices, faces, curves)
    return {"coverage": cov, "coverage_rms": coverage_rms(cov),
            "precision": precision(vertices, faces, curves), "n_curves": int(len(np.asarray(curves)))}
