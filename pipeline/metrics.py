"""Abstraction-quality metrics, exactly as defined in ``shared/notes/metrics.md`` (binding).

All geometry is in the normalised mesh frame (bbox centre, largest vertex norm 1). Curves are
cubic Béziers ``(N, 4, 3)``; they are evaluated here with our own Bernstein basis so the metrics
do not depend on the optimiser's code.

* :func:`coverage` - mean over 100k area-uniform surface samples (seed 0) of the *squared*
  distance to the nearest curve sample (pytorch3d ``chamfer_distance`` convention, one direction
  surface -> curves). ``coverage_rms = sqrt(coverage)``.
* :func:`precision` - mean unsigned distance of the curve samples (200 per curve) to the surface
  (exact point-triangle distance, open3d ``RaycastingScene``).
* :func:`line_chamfer` - symmetric chamfer in pixels between the ink pixel sets of two line images
  (distance transforms); :func:`mean_line_chamfer` averages it over views.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch

__all__ = ["bezier_points", "sample_surface", "sample_curves", "coverage", "coverage_rms",
           "precision", "curve_metrics", "ink_pixels", "line_chamfer", "mean_line_chamfer"]


def _np(x) -> np.ndarray:
    if hasattr(x, "detach"):  # torch tensor, without importing torch here
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def _check_mesh(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    v = _np(vertices)
    f = np.asarray(faces.detach().cpu().numpy() if hasattr(faces, "detach") else faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"vertices must be (V, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ValueError(f"faces must be (F, 3), got {f.shape}")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError("face indices out of range")
    return v, f


def _check_curves(curves) -> np.ndarray:
    c = _np(curves)
    if c.ndim != 3 or c.shape[1:] != (4, 3):
        raise ValueError(f"curves must be (N, 4, 3) cubic Bezier control points, got {c.shape}")
    if len(c) == 0:
        raise ValueError("need at least one curve")
    return c


# ----------------------------------------------------------------------------------------------
# sampling
# ----------------------------------------------------------------------------------------------

def bezier_points(curves, t) -> np.ndarray:
    """Evaluate cubic Béziers ``(N, 4, 3)`` at parameters ``t`` (T,) -> ``(N, T, 3)``.

    ``B(t) = (1-t)^3 P0 + 3 (1-t)^2 t P1 + 3 (1-t) t^2 P2 + t^3 P3``.
    """
    c = _check_curves(curves)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    s = 1.0 - t
    basis = np.stack([s ** 3, 3.0 * s * s * t, 3.0 * s * t * t, t ** 3], axis=1)  # (T, 4)
    return np.einsum("tk,nkd->ntd", basis, c)


def sample_curves(curves, n_per_curve: int = 200) -> np.ndarray:
    """``n_per_curve`` points per curve, uniform in t on [0, 1] (both ends included) -> (N*n, 3)."""
    if int(n_per_curve) < 2:
        raise ValueError(f"n_per_curve must be >= 2, got {n_per_curve}")
    t = np.linspace(0.0, 1.0, int(n_per_curve))
    return bezier_points(curves, t).reshape(-1, 3)


def sample_surface(vertices, faces, n: int = 100_000, seed: int = 0) -> np.ndarray:
    """``n`` points uniformly distributed by area on the triangle mesh -> (n, 3).

    Faces are drawn with probability proportional to their area, then a uniform point in the
    triangle with the square-root barycentric map. Deterministic for a given ``seed``.
    """
    v, f = _check_mesh(vertices, faces)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    total = area.sum()
    if not (total > 0 and np.isfinite(total)):
        raise ValueError("mesh has zero total area")
    rng = np.random.default_rng(seed)
    cdf = np.cumsum(area)
    idx = np.searchsorted(cdf, rng.random(int(n)) * cdf[-1], side="right")
    idx = np.minimum(idx, len(f) - 1)
    r1 = np.sqrt(rng.random(int(n)))[:, None]
    r2 = rng.random(int(n))[:, None]
    return (1.0 - r1) * a[idx] + r1 * (1.0 - r2) * b[idx] + r1 * r2 * c[idx]


# ----------------------------------------------------------------------------------------------
# 3D metrics
# ----------------------------------------------------------------------------------------------

def coverage(vertices, faces, curves, *, n_surface: int = 100_000, n_per_curve: int = 400,
             seed: int = 0) -> float:
    """Mean squared distance from area-uniform surface samples to the nearest curve sample.

    Lower is better; ``coverage_rms = sqrt(coverage)``. ``n_per_curve`` = 400 (>= the 200 that
    metrics.md requires) keeps the value within 1% of the dense limit for typical curve lengths.
    """
    from scipy.spatial import cKDTree

    surf = sample_surface(vertices, faces, n_surface, seed)
    pts = sample_curves(curves, n_per_curve)
    d, _ = cKDTree(pts).query(surf, k=1, workers=-1)
    return float(np.mean(d * d))


def coverage_rms(cov: float) -> float:
    """``sqrt(coverage)``, the readable form metrics.md also asks for."""
    return float(math.sqrt(cov)) if cov is not None and np.isfinite(cov) else float("nan")


def _raycasting_scene(vertices, faces):
    import open3d as o3d

    v, f = _check_mesh(vertices, faces)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(v, dtype=np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(f, dtype=np.uint32)))
    return scene


def precision(vertices, faces, curves, *, n_per_curve: int = 200) -> float:
    """Mean unsigned distance of curve samples (uniform in t) to the mesh surface. Lower is better."""
    import open3d as o3d

    pts = sample_curves(curves, n_per_curve)
    scene = _raycasting_scene(vertices, faces)
    d = scene.compute_distance(o3d.core.Tensor(pts.astype(np.float32))).numpy()
    return float(np.mean(d.astype(np.float64)))


def curve_metrics(vertices, faces, curves) -> dict[str, float]:
    """The 3D metrics of metrics.md with their binding parameters, as one dict."""
    cov = coverage(vertices, faces, curves)
    return {"coverage": cov, "coverage_rms": coverage_rms(cov),
            "precision": precision(vertices, faces, curves), "n_curves": int(len(_np(curves)))}


# ----------------------------------------------------------------------------------------------
# 2D line chamfer
# ----------------------------------------------------------------------------------------------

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


def _views(inks) -> list[np.ndarray]:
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
    cs, ts = _views(curve_inks), _views(target_inks)
    if len(cs) != len(ts) or not cs:
        raise ValueError(f"need the same non-zero number of views, got {len(cs)} and {len(ts)}")
    return float(np.mean([line_chamfer(c, t, threshold) for c, t in zip(cs, ts)]))


# --------------------------------------------------------------------------------------------------
# Perceptual metrics (only where pretrained weights exist; never from a random-weight network)
# --------------------------------------------------------------------------------------------------
def resize224(rgb: torch.Tensor) -> torch.Tensor:
    """(V, 3, H, W) -> (V, 3, 224, 224), antialiased bilinear (the perceptual metrics' resolution)."""
    import torch.nn.functional as F

    if rgb.shape[-1] == 224:
        return rgb
    return F.interpolate(rgb, size=(224, 224), mode="bilinear", antialias=True, align_corners=False)


def clip_image_score(curve_rgb: torch.Tensor, target_rgb: torch.Tensor, encoder) -> float:
    """CLIP^img: mean over views of ``(1 + cos(e_curve, e_target)) / 2`` with the encoder's final embedding.

    Args:
        curve_rgb, target_rgb: (V, 3, H, W) in [0, 1] (white background).
        encoder: a :class:`pipeline.encoders.ClipEncoder` (ViT-B/32 for the binding metric).
    """
    import torch.nn.functional as F

    with torch.no_grad():
        res = encoder.input_res
        a = F.interpolate(curve_rgb, size=(res, res), mode="bilinear", antialias=True, align_corners=False)
        b = F.interpolate(target_rgb, size=(res, res), mode="bilinear", antialias=True, align_corners=False)
        ea = encoder(encoder.normalize(a))[1]
        eb = encoder(encoder.normalize(b))[1]
        cos = F.cosine_similarity(ea, eb, dim=-1)
    return float(((1.0 + cos) / 2.0).mean())


def lpips_score(curve_rgb: torch.Tensor, target_rgb: torch.Tensor, model) -> float:
    """Mean LPIPS over views at 224^2 (inputs (V, 3, H, W) in [0, 1]; the model takes [-1, 1])."""
    with torch.no_grad():
        d = model(resize224(curve_rgb) * 2.0 - 1.0, resize224(target_rgb) * 2.0 - 1.0)
    return float(d.mean())


def perceptual_metrics(curve_ink: torch.Tensor, target_rgb: torch.Tensor, *, weights_dir: str | None = None
                       ) -> dict:
    """LPIPS (AlexNet, v0.1) and CLIP^img (ViT-B/32) on the novel views, or ``None`` with the reason.

    Nothing is downloaded here and random-weight networks are never used: a metric whose pretrained
    weights are not on disk is reported as ``None`` together with a note saying why.
    """
    from .encoders import build_lpips, resolve_encoder
    from .errors import UserError

    curve_rgb = (1.0 - curve_ink).clamp(0, 1).expand(-1, 3, -1, -1)
    out: dict = {"lpips": None, "clip_img": None, "perceptual_note": []}
    try:
        out["lpips"] = lpips_score(curve_rgb, target_rgb, build_lpips("alex", weights_dir=weights_dir,
                                                                      download=False))
    except UserError as e:
        out["perceptual_note"].append(f"lpips: {e}")
    try:
        choice = resolve_encoder("clip", "ViT-B/32", weights_dir=weights_dir, download=False)
        out["clip_img"] = clip_image_score(curve_rgb, target_rgb, choice.encoder)
    except UserError as e:
        out["perceptual_note"].append(f"clip_img: {e}")
    out["perceptual_note"] = "; ".join(out["perceptual_note"]) or None
    return out
