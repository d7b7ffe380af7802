"""Soft line precision and recall: differentiable stand-ins for the line metrics of notes/metrics.md.

Both saturate: a curve sample far from every line scores 0 and gets no pull (unlike a chamfer, which drags a
stroke across the shape towards the nearest line), and a line pixel far from every curve is simply undrawn.
Used by the final polish of a stage (:mod:`pipeline.optimize.polish`) and the continuous ceiling
(``benchmarks/ceiling.py``).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F

from .regularizers import nearest_sq_dist

__all__ = ["line_distances", "soft_line_precision", "soft_line_recall"]


def line_distances(ink: np.ndarray) -> torch.Tensor:
    """(V, R, R) line ink in [0, 1] -> (V, 1, R, R) float32 pixel distance to the nearest pixel with ink > 0.5
    (1e4 everywhere in a view without lines)."""
    from scipy.ndimage import distance_transform_edt

    out = []
    for m in np.asarray(ink) > 0.5:
        out.append(distance_transform_edt(~m) if m.any() else np.full(m.shape, 1e4))
    return torch.tensor(np.stack(out), dtype=torch.float32)[:, None]


def _segments(curves: torch.Tensor, cameras: Sequence, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Projected segment midpoints (V, C, n - 1, 2) pixels and lengths (V, C, n - 1) pixels."""
    from ..geometry.cameras import project
    from ..geometry.curves import evaluate

    uv, _ = project(evaluate(curves, n), cameras)
    return 0.5 * (uv[:, :, 1:] + uv[:, :, :-1]), (uv[:, :, 1:] - uv[:, :, :-1]).norm(dim=-1)


def _lookup(dist: torch.Tensor, mid: torch.Tensor) -> torch.Tensor:
    """Bilinear ``dist`` (V, 1, R, R) at pixel positions ``mid`` (V, ..., 2) -> (V, ...)."""
    res = dist.shape[-1]
    grid = (mid / (res - 1) * 2 - 1).reshape(len(dist), 1, -1, 2)   # pixel centres at integer positions
    d = F.grid_sample(dist.to(mid.dtype), grid, align_corners=True, padding_mode="border")
    return d.reshape(mid.shape[:-1])


def soft_line_precision(curves: torch.Tensor, cameras: Sequence, dist: torch.Tensor, *, tol_px: float,
                        temp_px: float, n: int = 48, visible: torch.Tensor | None = None) -> torch.Tensor:
    """Differentiable line precision of ``curves`` on views whose line distance transforms are ``dist``.

    Args:
        curves: (C, 4, 3) cubic Béziers (normalised frame); gradients flow to them.
        cameras: V cameras of one resolution R (:class:`pipeline.geometry.cameras.Camera`).
        dist: (V, 1, R, R) distance in pixels from each pixel to the nearest line pixel of its view
            (:func:`line_distances`).
        tol_px: the tolerance (pixels): a sample this far from a line counts one half.
        temp_px: the softness of the step at ``tol_px`` (pixels), > 0.
        n: samples per curve.
        visible: optional (V, C, n - 1) weights of the segments (1 = drawn, 0 = hidden by the surface), as for
            the ``*_visible`` metric; None = all drawn.

    Returns:
        scalar in [0, 1]: per view, the mean of ``sigmoid((tol - d) / temp)`` over the projected segments
        weighted by their projected length (ink is proportional to it), ``d`` the bilinear distance at the
        segment's midpoint; then the mean over views.
    """
    mid, w = _segments(curves, cameras, n)
    if visible is not None:
        w = w * visible.to(w.dtype)
    s = torch.sigmoid((float(tol_px) - _lookup(dist, mid)) / float(temp_px))
    return ((w * s).sum((1, 2)) / w.sum((1, 2)).clamp_min(1e-9)).mean()


def soft_line_recall(curves: torch.Tensor, cameras: Sequence, line_px: Sequence[torch.Tensor], *, tol_px: float,
                     temp_px: float, n: int = 48) -> torch.Tensor:
    """Differentiable line recall: per view, the mean over its line pixels of ``sigmoid((tol - d) / temp)``,
    ``d`` the distance in pixels to the nearest projected curve sample; then the mean over views.

    Args:
        curves: (C, 4, 3) cubic Béziers; gradients flow to them.
        cameras: V cameras of one resolution.
        line_px: V tensors (L_v, 2) of line pixel positions (x, y) in pixels (a subset is fine); an empty one
            scores 1 (nothing to draw).
        tol_px, temp_px, n: as for :func:`soft_line_precision`.

    Returns:
        scalar in [0, 1].
    """
    from ..geometry.cameras import project
    from ..geometry.curves import evaluate

    if len(line_px) != len(cameras):
        raise ValueError(f"need one line pixel set per camera, got {len(line_px)} for {len(cameras)}")
    uv, _ = project(evaluate(curves, n).reshape(-1, 3), cameras)      # (V, C * n, 2)
    out = []
    for v, px in enumerate(line_px):
        if len(px) == 0:
            out.append(uv.new_ones(()))
            continue
        d = nearest_sq_dist(px.to(uv.dtype), uv[v]).clamp_min(1e-12).sqrt()
        out.append(torch.sigmoid((float(tol_px) - d) / float(temp_px)).mean())
    return torch.stack(out).mean()
