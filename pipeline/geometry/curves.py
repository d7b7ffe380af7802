"""Cubic Bézier curves in 3D: a tensor (N, 4, 3) of control points P0..P3 in the normalised frame.

``B(t) = (1-t)^3 P0 + 3 (1-t)^2 t P1 + 3 (1-t) t^2 P2 + t^3 P3``, ``t in [0, 1]``.
"""

from __future__ import annotations

import numpy as np
import torch

from ..checks import check_shape

__all__ = ["bernstein", "evaluate", "lengths", "furthest_point_seeds", "random_walk_curves", "init_curves"]


def bernstein(t: torch.Tensor) -> torch.Tensor:
    """Cubic Bernstein basis. t (S,) -> (S, 4)."""
    s = 1.0 - t
    return torch.stack([s * s * s, 3.0 * s * s * t, 3.0 * s * t * t, t * t * t], dim=-1)


def evaluate(curves: torch.Tensor, t: torch.Tensor | int) -> torch.Tensor:
    """Points on the curves.

    Args:
        curves: (N, 4, 3) control points.
        t: (S,) parameters in [0, 1], or an int S for ``linspace(0, 1, S)``.

    Returns:
        (N, S, 3) points; differentiable w.r.t. ``curves``.
    """
    check_shape(curves, ["N", "4", "3"], "curves")
    if isinstance(t, int):
        t = torch.linspace(0.0, 1.0, t, dtype=curves.dtype, device=curves.device)
    return torch.einsum("sk,nkd->nsd", bernstein(t.to(curves.dtype)), curves)


def sub_curves(curves: torch.Tensor, a: torch.Tensor | float, b: torch.Tensor | float) -> torch.Tensor:
    """The pieces of the cubics (N, 4, 3) between parameters ``a`` and ``b`` (floats or (N,)), as cubics (N, 4, 3)
    of their own: piece(s) = curve(a + s (b - a)) for s in [0, 1] (control points by blossoming)."""
    check_shape(curves, ["N", "4", "3"], "curves")
    n = len(curves)
    a = torch.as_tensor(a, dtype=curves.dtype).expand(n).reshape(n, 1, 1)
    b = torch.as_tensor(b, dtype=curves.dtype).expand(n).reshape(n, 1, 1)

    def blossom(u1: torch.Tensor, u2: torch.Tensor, u3: torch.Tensor) -> torch.Tensor:
        p = curves
        for u in (u1, u2, u3):      # de Casteljau with a parameter of its own at each level
            p = (1.0 - u) * p[:, :-1] + u * p[:, 1:]
        return p[:, 0]

    return torch.stack([blossom(a, a, a), blossom(a, a, b), blossom(a, b, b), blossom(b, b, b)], dim=1)


def lengths(curves: torch.Tensor, samples: int = 64) -> torch.Tensor:
    """Polyline length of each curve with ``samples`` points: (N,)."""
    p = evaluate(curves, samples)
    return (p[:, 1:] - p[:, :-1]).norm(dim=-1).sum(dim=1)


def furthest_point_seeds(points: np.ndarray, k: int, *, seed: int = 0,
                         existing: np.ndarray | None = None) -> np.ndarray:
    """Indices of ``k`` furthest-point samples of ``points`` (P, 3).

    Without ``existing`` this is fpsample's KD-tree bucket FPS starting at a seeded random point.
    With ``existing`` (M, 3) (e.g. samples of already placed curves) a greedy FPS starts from the
    distances to those points, so new seeds go where nothing is yet (fpsample has no start set).
    """
    P = len(points)
    if k <= 0:
        return np.zeros(0, dtype=np.int64)
    if k > P:
        raise ValueError(f"cannot pick {k} seeds from {P} points")
    import fpsample

    rng = np.random.default_rng(seed)
    pts = np.asarray(points, dtype=np.float32)
    if existing is None or len(existing) == 0:
        idx = fpsample.bucket_fps_kdline_sampling(pts, k, h=5, start_idx=int(rng.integers(P)))
        return np.asarray(idx, dtype=np.int64)
    # Greedy FPS seeded with the distances to the existing points (k is small, P a few thousand).
    from scipy.spatial import cKDTree

    d = cKDTree(np.asarray(existing, dtype=np.float64)).query(pts.astype(np.float64))[0]
    out = np.empty(k, dtype=np.int64)
    for i in range(k):
        j = int(np.argmax(d))
        out[i] = j
        d = np.minimum(d, np.linalg.norm(pts - pts[j], axis=1))
    return out


def random_walk_curves(starts: torch.Tensor, sigma: float, generator: torch.Generator) -> torch.Tensor:
    """The authors' initialisation: P0 = start, P_{j+1} = P_j + N(0, sigma^2 I).

    Args:
        starts: (N, 3) first control points.
        sigma: step standard deviation (normalised units; authors: 0.04).
        generator: seeded torch generator.

    Returns:
        (N, 4, 3) control points.
    """
    steps = torch.randn((starts.shape[0], 3, 3), generator=generator, dtype=starts.dtype) * sigma
    walk = torch.cumsum(steps, dim=1) + starts[:, None, :]
    return torch.cat([starts[:, None, :], walk], dim=1)


def init_curves(surface_points: np.ndarray, n: int, *, sigma: float = 0.04, seed: int = 0,
                existing: torch.Tensor | None = None) -> torch.Tensor:
    """Furthest-point seeds on the surface plus the Gaussian random walk: (n, 4, 3) float32.

    Args:
        surface_points: (P, 3) points sampled on the surface (normalised frame).
        n: number of curves.
        sigma: random-walk step (normalised units).
        seed: seeds the start index and the walk.
        existing: optional (M, 4, 3) curves already placed; new seeds are furthest from them.
    """
    ex = None
    if existing is not None and len(existing):
        ex = evaluate(existing.detach().double(), 32).reshape(-1, 3).numpy()
    idx = furthest_point_seeds(surface_points, n, seed=seed, existing=ex)
    gen = torch.Generator().manual_seed(int(seed) + 7919)
    starts = torch.as_tensor(surface_points[idx], dtype=torch.float32)
    return random_walk_curves(starts, sigma, gen)
