"""Line chamfer of metrics.md: symmetric chamfer in pixels between the ink pixels of two line images
(distance transforms), averaged over the novel views."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

__all__ = ["ink_pixels", "line_chamfer", "mean_line_chamfer", "as_views"]


def _np(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)

def ink_pixels(ink, threshold: float = 0.5) -> np.ndarray:
    """Boolean (H, W) mask of line pixels of an ink map (1 = black): ``ink > threshold``.

    metrics.md's "ink < 0.5" is read as *gray* < 0.5, i.e. darker than mid-gray, which in the
    project's ink convention (ink = 1 - gray) is ``ink > 0.5``. Leading singleton axes
    ((1, H, W), (1, 1, H, W)) are dropped.
    """
    a = _np(ink)
    while a.ndim > 2 and a.shape[0] == 1:
        a = a[0]
    if a.ndim != 2:
        raise ValueError(f"ink map must be (H, W) (or with leading 1-axes), got {a.shape}")
    return a > threshold


def line_chamfer(curve_ink, target_ink, threshold: float = 0.5) -> float:
    """Symmetric chamfer distance in pixels between the ink pixels of two line images.

    ``0.5 * (mean_{p in A} d(p, B) + mean_{q in B} d(q, A))`` with Euclidean pixel distances from
    ``scipy.ndimage.distance_transform_edt``. Empty sets: both empty -> 0.0 (identical blank
    images); exactly one empty -> the image diagonal ``sqrt(H^2 + W^2)`` (the largest possible
    distance), so a blank render is penalised instead of producing NaN.
    """
    from scipy.ndimage import distance_transform_edt

    a = ink_pixels(curve_ink, threshold)
    b = ink_pixels(target_ink, threshold)
    if a.shape != b.shape:
        raise ValueError(f"image shapes differ: {a.shape} vs {b.shape}")
    na, nb = int(a.sum()), int(b.sum())
    if na == 0 and nb == 0:
        return 0.0
    if na == 0 or nb == 0:
        return float(math.hypot(*a.shape))
    dist_to_b = distance_transform_edt(~b)  # at every pixel: distance to the nearest B pixel
    dist_to_a = distance_transform_edt(~a)
    return float(0.5 * (dist_to_b[a].mean() + dist_to_a[b].mean()))


def as_views(inks) -> list[np.ndarray]:
    if isinstance(inks, (list, tuple)):
        return [_np(x) for x in inks]
    arr = _np(inks)
    if arr.ndim == 4:  # (B, 1, H, W)
        if arr.shape[1] != 1:
            raise ValueError(f"ink batch must be (B, 1, H, W), got {arr.shape}")
        arr = arr[:, 0]
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3:
        raise ValueError(f"ink batch must be (B, H, W) or (B, 1, H, W), got {arr.shape}")
    return list(arr)


def mean_line_chamfer(curve_inks: Sequence | np.ndarray, target_inks: Sequence | np.ndarray,
                      threshold: float = 0.5) -> float:
    """Mean of :func:`line_chamfer` over paired views ((B, 1, H, W), (B, H, W) or lists)."""
    cs, ts = as_views(curve_inks), as_views(target_inks)
    if len(cs) != len(ts) or not cs:
        raise ValueError(f"need the same non-zero number of views, got {len(cs)} and {len(ts)}")
    return float(np.mean([line_chamfer(c, t, threshold) for c, t in zip(cs, ts)]))

