"""The precision guard of the coverage term: how far strokes may leave the shape's lines to cover it.

At every validation the loop measures the line precision of all curves on the training views (the metric of
``shared/notes/metrics.md`` at the training resolution: the share of curve pixels within ``coverage_floor_px``
of each view's Freestyle lines, averaged over the views) and steps the coverage term's weight with
:func:`next_weight`. Functional: the loop holds the state (weight, line maps) and checkpoints it.
"""

from __future__ import annotations

import numpy as np
import torch

from ..checks import check_shape
from ..config.schema import StageConfig
from ..evidence.select import line_neighbourhoods
from ..geometry.cameras import Camera, project
from ..geometry.curves import evaluate
from ..raster import rasterize_polylines

__all__ = ["near_maps", "line_precision", "next_weight", "top_weight"]


def near_maps(lines: torch.Tensor | np.ndarray, res: int, radius_px: float, device: torch.device | str = "cpu",
              views: int | None = None) -> torch.Tensor:
    """(V, R, R) bool on ``device``: the pixels within ``radius_px`` of a line pixel of each view
    (:func:`pipeline.evidence.select.line_neighbourhoods`).

    Args:
        lines: (V, R, R) line ink in [0, 1] (> 0.5 is a line) or bool line pixels of the training views.
        views: the number of views V expected (None: any).
    """
    check_shape(lines, ["V" if views is None else str(views), str(res), str(res)], "guard_lines")
    return torch.from_numpy(line_neighbourhoods(lines, radius_px)).to(device)


def line_precision(curves: torch.Tensor, mask: torch.Tensor, t: torch.Tensor, cameras: list[Camera],
                   near: torch.Tensor, width: float, chunk: int = 8) -> float:
    """Mean over the views of the share of curve pixels (ink > 0.5) on ``near``.

    Args:
        curves: (N, 4, 3) control points; ``mask`` (N,) bool, the curves drawn.
        t: (S,) curve parameters sampled for the polylines.
        cameras: the V cameras of ``near`` (V, R, R); ``width`` stroke width in pixels at R.
    """
    res = near.shape[-1]
    per_view = []
    with torch.no_grad():
        pts = evaluate(curves.detach(), t)
        for i in range(0, len(near), chunk):
            uv, _ = project(pts, cameras[i : i + chunk])
            ink = rasterize_polylines(uv, res, width, curve_mask=mask)[:, 0] > 0.5
            drawn = ink.flatten(1).sum(1).float()
            good = (ink & near[i : i + chunk]).flatten(1).sum(1).float()
            per_view.append(torch.where(drawn > 0, good / drawn.clamp(min=1), torch.zeros_like(drawn)))
    return float(torch.cat(per_view).mean())


def top_weight(cfg: StageConfig) -> float:
    """The largest coverage weight the guard may reach."""
    return float(max(cfg.w_coverage_max, cfg.w_coverage))


def next_weight(w: float, precision: float, coverage: float, cfg: StageConfig) -> float:
    """One step of the guard: below ``coverage_floor`` the weight halves (under ``w_coverage``: 0); at or
    above it, while ``coverage`` misses ``coverage_target``, it doubles (from 0: ``w_coverage``), up to
    ``w_coverage_max``; otherwise it stays."""
    if precision < cfg.coverage_floor:
        return 0.0 if w <= cfg.w_coverage else w / 2.0
    if coverage > cfg.coverage_target:
        return float(cfg.w_coverage) if w == 0 else min(2.0 * w, top_weight(cfg))
    return float(w)
