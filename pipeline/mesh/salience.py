"""Which colour edges a viewer reads as a pattern: the contrast of each colour-edge point on the surface.

:func:`pipeline.mesh.colour_edges.texture_edge_points` finds every place where the surface's colour changes at
the texture's own scale: the borders of spots, stripes, eyes and labels, but also a smooth gradient's Canny
ridges, the grain and pores of a photograph, its texels and the seams between UV islands. What tells them apart
is the contrast at the scale of a stroke, measured on the surface itself (so UV islands, mirrored charts and
vertex colours are all one colour field):

- the surface is sampled densely with its colour (:func:`surface_colour_samples`: the texture through the UVs
  times the vertex colours, the solid colour of an atlas tile);
- around each edge point, the samples within ``radius`` (0.02 in the normalised frame, the tolerance a stroke
  draws within) are split in two by a line through the point in the tangent plane, in 8 directions; the
  **contrast** is the largest channel difference of the two halves' mean colours, over those directions
  (:func:`edge_contrast`).

A step between two flat colours of heights h differs by about h; a smooth gradient of slope s by about
s * radius (a hue ramp round a sphere: ~0.02); grain, texels and noise average out in each half; a UV seam is no
edge on the surface. A thin painted line of width w still differs by about 4 w h / (pi radius).
"""

from __future__ import annotations

import numpy as np

from .colour_edges import unit_colours

__all__ = ["surface_colour_samples", "edge_contrast", "SALIENCE_RADIUS", "SAMPLE_DENSITY"]

SALIENCE_RADIUS = 0.02      # neighbourhood of an edge point (normalised frame): the tolerance a stroke draws within
SAMPLE_DENSITY = 40_000     # colour samples per unit of surface area (~50 within a radius-0.02 disc)
DIRECTIONS = 8              # directions in the tangent plane the neighbourhood is split across
_MAX_SAMPLES = 1_500_000


def surface_colour_samples(V: np.ndarray, F: np.ndarray, uv: np.ndarray | None, image: np.ndarray | None,
                           colors: np.ndarray | None, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform samples of the surface with their colour: points (S, 3) and RGB (S, 3) in [0, 1].

    The colour is the texture ``image`` (H, W, 3+; uint8 0..255 read as / 255, or float in [0, 1]) at the
    interpolated UV (nearest texel, a repeated texture wrapped) times the interpolated vertex colours (either may
    be missing; neither: white). About :data:`SAMPLE_DENSITY` samples per unit of area (at most 1.5 M)."""
    V, F = np.asarray(V, np.float64), np.asarray(F, np.int64)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    n = int(min(_MAX_SAMPLES, max(20_000, SAMPLE_DENSITY * area.sum())))
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(area)
    f = np.minimum(np.searchsorted(cdf, rng.random(n) * cdf[-1], side="right"), len(F) - 1)
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    w = np.stack([1.0 - r1, r1 * (1.0 - r2), r1 * r2], axis=1)
    points = np.einsum("nk,nkd->nd", w, V[F[f]])
    rgb = np.ones((n, 3))
    if uv is not None and image is not None:
        img = np.asarray(image)                     # uint8 or float: only the sampled texels are converted
        H, W = img.shape[:2]
        fuv = np.asarray(uv, np.float64)[F[f]]                           # (n, 3, 2)
        fuv = fuv - np.floor(fuv.min(axis=1, keepdims=True) + 1e-9)       # a repeated texture's first repeat
        p = np.einsum("nk,nkd->nd", w, fuv)
        j = np.clip(np.floor(p[:, 0] * W).astype(np.int64), 0, W - 1)
        i = np.clip(np.floor((1.0 - p[:, 1]) * H).astype(np.int64), 0, H - 1)
        rgb = rgb * unit_colours(img[i, j, :3])
    if colors is not None:
        rgb = rgb * np.einsum("nk,nkd->nd", w, np.asarray(colors, np.float64)[F[f]])
    return points, rgb


def edge_contrast(points: np.ndarray, samples: np.ndarray, rgb: np.ndarray, *,
                  radius: float = SALIENCE_RADIUS, chunk: int = 4096) -> np.ndarray:
    """(P,) the contrast of each edge point (module docstring): the largest channel difference between the mean
    colours of the samples (S, 3) with colours ``rgb`` (S, 3) on either side of a line through the point in its
    tangent plane (the two principal axes of the neighbours within ``radius``), the largest over
    :data:`DIRECTIONS` directions; 0 where fewer than 8 samples lie within ``radius``."""
    from scipy.spatial import cKDTree

    points = np.asarray(points, np.float64)
    out = np.zeros(len(points))
    if len(points) == 0 or len(samples) == 0:
        return out
    tree = cKDTree(samples)
    for lo in range(0, len(points), chunk):
        p = points[lo:lo + chunk]
        hits = tree.query_ball_point(p, radius)
        sizes = np.array([len(h) for h in hits])
        if not sizes.any():
            continue
        owner = np.repeat(np.arange(len(p)), sizes)
        idx = np.concatenate([np.asarray(h, np.int64) for h in hits])
        dx = samples[idx] - p[owner]                                          # (M, 3)
        col = rgb[idx]
        # the tangent plane: the two principal axes of the neighbours' offsets
        n = len(p)
        cov = np.stack([np.bincount(owner, weights=dx[:, i] * dx[:, j], minlength=n)
                        for i in range(3) for j in range(3)], 1).reshape(n, 3, 3)
        axes = np.linalg.eigh(cov)[1]                                         # ascending: axes[..., 0] the normal
        e1, e2 = axes[:, :, 2][owner], axes[:, :, 1][owner]
        a1, a2 = (dx * e1).sum(1), (dx * e2).sum(1)
        diff = np.zeros(n)
        ok = sizes >= 8
        for theta in np.arange(DIRECTIONS) * np.pi / DIRECTIONS:               # the split across each direction
            side = np.cos(theta) * a1 + np.sin(theta) * a2 > 0
            n_pos = np.bincount(owner, weights=side, minlength=n)
            n_neg = sizes - n_pos
            s_pos = np.stack([np.bincount(owner, weights=col[:, c] * side, minlength=n) for c in range(3)], 1)
            s_all = np.stack([np.bincount(owner, weights=col[:, c], minlength=n) for c in range(3)], 1)
            d = np.abs(s_pos / np.maximum(n_pos, 1)[:, None] - (s_all - s_pos) / np.maximum(n_neg, 1)[:, None]).max(1)
            diff = np.maximum(diff, np.where((n_pos >= 2) & (n_neg >= 2), d, 0.0))
        out[lo:lo + chunk] = np.where(ok, diff, 0.0)
    return out
