"""Choosing a stage's starting curves among candidate line curves: best score first, or greedy coverage.

Candidates are curves that already lie on lines (chains of stable evidence, lifted contours). Taking the
longest or most stable first piles them onto the few places with most evidence (a cow's head, a teapot's
rim) and leaves flanks and bodies undrawn, which the coverage metric (``shared/notes/metrics.md``) punishes.
:func:`select_coverage` instead takes, one at a time, the candidate that most reduces the surface's squared
distance to the curves placed so far (a facility-location greedy), times its line weight:

    gain(c) = w_c * sum_p max(0, D(p) - min(d_c(p)^2, cap^2)),   D(p) = min(cap^2, d(p, placed)^2)

over surface samples p, so a candidate that redraws a placed line gains nothing and a long line on an
undrawn part gains most. ``cap`` bounds the gain of a single far-away point (a curve never "covers" what
is further than ``cap`` from it).
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["select_coverage", "sample_sq_dists", "line_support", "line_neighbourhoods"]


def select_coverage(samples: np.ndarray, weights: np.ndarray, surface: np.ndarray, n: int, *,
                    placed: np.ndarray | None = None, cap: float = 0.25, min_gain: float = 0.0) -> list[int]:
    """Indices of up to ``n`` candidates in the order a greedy coverage selection takes them.

    Args:
        samples: (N, S, 3) points along each candidate curve (normalised frame).
        weights: (N,) line weight of each candidate (e.g. mean stability; 1 for outlines), >= 0.
        surface: (P, 3) surface samples whose coverage is scored.
        n: budget.
        placed: (M, 3) samples of curves already placed (frozen, or taken by another family), or None.
        cap: distance (world units) beyond which a surface point counts as uncovered anyway.
        min_gain: stop when the best remaining gain per surface point falls below this (squared units).

    Returns:
        candidate indices, best first; fewer than ``n`` when candidates run out or gains fall below ``min_gain``.
    """
    samples = np.asarray(samples, dtype=np.float64)
    if samples.ndim != 3 or samples.shape[-1] != 3:
        raise ValueError(f"samples must be (N, S, 3), got {samples.shape}")
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if len(w) != len(samples):
        raise ValueError(f"weights must be ({len(samples)},), got {w.shape}")
    if n <= 0 or len(samples) == 0:
        return []
    surf = torch.as_tensor(np.asarray(surface, dtype=np.float64)).reshape(-1, 3)
    cap2 = float(cap) ** 2
    cur = torch.full((len(surf),), cap2, dtype=torch.float64)
    if placed is not None and len(placed):
        cur = torch.minimum(cur, _min_sq_dist(surf, torch.as_tensor(np.asarray(placed, dtype=np.float64))))
    cand = torch.as_tensor(samples)
    d2 = sample_sq_dists(cand, surf).clamp(max=cap2)  # (N, P)
    wt = torch.as_tensor(w)
    taken: list[int] = []
    free = torch.ones(len(cand), dtype=torch.bool)
    for _ in range(min(int(n), len(cand))):
        gain = (cur.unsqueeze(0) - d2).clamp(min=0.0).mean(dim=1) * wt
        gain[~free] = -1.0
        best = int(torch.argmax(gain))
        if gain[best] <= min_gain:
            break
        taken.append(best)
        free[best] = False
        cur = torch.minimum(cur, d2[best])
    return taken


def _min_sq_dist(points: torch.Tensor, curve: torch.Tensor) -> torch.Tensor:
    """(P,) squared distance from each of ``points`` (P, 3) to its nearest point of ``curve`` (S, 3)."""
    out = torch.empty(len(points), dtype=torch.float64)
    for a in range(0, len(points), 8192):
        out[a : a + 8192] = torch.cdist(points[a : a + 8192], curve.reshape(-1, 3)).amin(dim=1) ** 2
    return out


def sample_sq_dists(samples: torch.Tensor, surface: torch.Tensor) -> torch.Tensor:
    """(N, P) float64 squared distance from each surface point (P, 3) to the nearest of each candidate's
    samples (N, S, 3)."""
    surface = torch.as_tensor(surface, dtype=torch.float64)
    return torch.stack([_min_sq_dist(surface, torch.as_tensor(c, dtype=torch.float64)) for c in samples])


def line_neighbourhoods(ink, radius_px: float) -> np.ndarray:
    """(V, R, R) bool: the pixels within ``radius_px`` of a line pixel (ink > 0.5) of each view.

    Args:
        ink: (V, R, R) line ink in [0, 1] (1 = line) or bool line pixels, numpy or torch.
    """
    from scipy.ndimage import distance_transform_edt

    ink = np.asarray(ink.detach().cpu() if isinstance(ink, torch.Tensor) else ink, dtype=np.float32)
    return np.stack([distance_transform_edt(ink[v] <= 0.5) <= radius_px for v in range(len(ink))])


def line_support(samples: np.ndarray, cameras: list, ink: np.ndarray | None = None, radius_px: float = 2.0, *,
                 near: np.ndarray | None = None) -> np.ndarray:
    """How consistently each candidate lies on the shape's lines across views: (N,) in [0, 1].

    For every view, the share of a candidate's samples that project within ``radius_px`` of a line pixel of
    that view's line image; averaged over the views. A crease or a spine drawn from every side scores near 1;
    a silhouette of one view, which is an interior stroke from the others, scores low.

    Args:
        samples: (N, S, 3) points along each candidate (normalised frame).
        cameras: V cameras of the line images (one resolution R).
        ink: (V, R, R) line ink in [0, 1] (1 = line), e.g. the training views' Freestyle renders.
        radius_px: tolerance in pixels of those images.
        near: instead of ``ink``, its (V, R, R) :func:`line_neighbourhoods` computed already.
    """
    from ..geometry.cameras import project

    samples = np.asarray(samples, dtype=np.float64)
    if near is None:
        ink = np.asarray(ink)
        if ink.ndim != 3 or len(ink) != len(cameras):
            raise ValueError(f"ink must be (V={len(cameras)}, R, R), got {ink.shape}")
        near = line_neighbourhoods(ink, radius_px)
    elif near.ndim != 3 or len(near) != len(cameras):
        raise ValueError(f"near must be (V={len(cameras)}, R, R), got {near.shape}")
    if len(samples) == 0:
        return np.zeros(0)
    res = near.shape[-1]
    uv, _ = project(torch.as_tensor(samples, dtype=torch.float64), cameras)       # (V, N, S, 2)
    uv = uv.numpy()
    hits = np.zeros(samples.shape[:2])
    for v in range(len(cameras)):
        u = np.clip(np.floor(uv[v, ..., 0]).astype(int), 0, res - 1)
        w = np.clip(np.floor(uv[v, ..., 1]).astype(int), 0, res - 1)
        inside = (uv[v, ..., 0] >= 0) & (uv[v, ..., 0] < res) & (uv[v, ..., 1] >= 0) & (uv[v, ..., 1] < res)
        hits += near[v][w, u] & inside
    return hits.mean(axis=1) / len(cameras)
