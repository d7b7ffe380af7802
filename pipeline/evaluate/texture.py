"""The texture metrics of ``shared/notes/metrics.md`` ("Texture", binding).

* :func:`texture_edge_points` (:mod:`pipeline.mesh.colour_edges`) - where the surface's colour changes, on the
  surface itself (texture-image edges through the UVs, vertex and material colour borders), one point per 0.005
  voxel of the normalised frame.
* :func:`texture_recall` - the share of those points within 0.02 of the curves.
* :func:`texture_line_scores` - ``line_precision_texture`` / ``line_recall_texture`` (B = the texture lines of
  the novel views' albedo renders, :func:`pipeline.render.targets.texture_lines`) and ``line_*_all`` (B = the
  visible Freestyle lines united with them), at 4 px, A = the visible curve ink.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ..mesh.colour_edges import VOXEL, texture_edge_points

__all__ = ["VOXEL", "RECALL_RADIUS", "CURVE_SAMPLES", "texture_edge_points", "texture_recall", "texture_line_scores",
           "NO_APPEARANCE"]

RECALL_RADIUS = 0.02
CURVE_SAMPLES = 256         # samples per curve (at least)
#: why the texture metrics are null for a mesh without an appearance
NO_APPEARANCE = "the mesh has no appearance (no texture, material or vertex colours): no texture metrics"


def texture_recall(points: np.ndarray, curves: Any, n_per_curve: int = CURVE_SAMPLES,
                   radius: float = RECALL_RADIUS) -> float | None:
    """Share of texture edge points (P, 3) within ``radius`` of curves (N, 4, 3) sampled at ``n_per_curve`` points
    each (uniform t); None without points, 0 without curves."""
    import torch
    from scipy.spatial import cKDTree

    from ..geometry.curves import evaluate

    if len(points) == 0:
        return None
    c = torch.as_tensor(np.asarray(curves.detach().cpu().numpy() if hasattr(curves, "detach") else curves),
                        dtype=torch.float64)
    if len(c) == 0:
        return 0.0
    samples = evaluate(c, max(int(n_per_curve), CURVE_SAMPLES)).reshape(-1, 3).numpy()
    d, _ = cKDTree(samples).query(np.asarray(points, np.float64), k=1)
    return float(np.mean(d <= radius))


def texture_line_scores(visible_inks: Sequence[Any], lines: np.ndarray, freestyle_visible: Sequence[Any]
                        ) -> dict[str, float | None]:
    """``line_precision_texture``, ``line_recall_texture`` (B = ``lines``) and ``line_precision_all``,
    ``line_recall_all``, ``line_f_all`` (B = the visible Freestyle ink > 0.5 united with ``lines``) at 4 px.

    Args:
        visible_inks: V curve ink maps (R, R) with the hidden parts removed (as for ``line_*_visible``).
        lines: (V, R, R) bool texture lines of the same views.
        freestyle_visible: V visible-line Freestyle ink maps (R, R).
    The ``_texture`` values are None when no view has a texture line (nothing to recall).
    """
    from .lines import MAIN_TOL_PX, line_scores

    inks = [np.asarray(x, np.float32) for x in visible_inks]
    tex = [np.asarray(x, np.float32) for x in lines]
    out: dict[str, float | None] = {}
    s = line_scores(inks, tex, taus=(MAIN_TOL_PX,), suffix="_texture")
    has = any(t.any() for t in tex)
    out["line_precision_texture"] = s["line_precision_texture"] if has else None
    out["line_recall_texture"] = s["line_recall_texture"] if has else None
    both = [np.maximum(np.asarray(f, np.float32), t) for f, t in zip(freestyle_visible, tex)]
    out.update(line_scores(inks, both, taus=(MAIN_TOL_PX,), suffix="_all"))
    return out
