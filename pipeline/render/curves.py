"""Renders of 3D curves (no gradient): ink images of curves seen by cameras, for evaluation and exports."""

from __future__ import annotations

import torch

from ..geometry.cameras import Camera, project
from ..geometry.curves import evaluate
from ..raster import rasterize_polylines, recommended_samples, stroke_width_px

__all__ = ["render_curves"]


def render_curves(curves: torch.Tensor, cameras: list[Camera], *, width_at_512: float = 3.0,
                  samples: int | None = None, chunk: int = 8) -> torch.Tensor:
    """Ink renders of ``curves`` (N, 4, 3) in each camera: (V, 1, R, R), no gradient."""
    res = cameras[0].res
    S = samples or recommended_samples(res)
    out = []
    with torch.no_grad():
        pts = evaluate(curves.float(), S)
        for i in range(0, len(cameras), chunk):
            uv, _ = project(pts, cameras[i : i + chunk])
            out.append(rasterize_polylines(uv, res, stroke_width_px(res, width_at_512)))
    if not out:
        return torch.zeros(0, 1, res, res)
    return torch.cat(out)
