"""Target images of the optimisation, read from a render folder (see ``pipeline.render``).

A render folder holds ``cameras.json``, ``freestyle/NNNN.png`` (black lines on white), ``surface/NNNN.png``
(RGB, white background), ``depth/NNNN.npy`` (planar depth, inf = background) and, for a mesh with an appearance,
``albedo/NNNN.png`` (the unlit base colour, white background). :func:`texture_lines` finds the texture's
lines in albedo renders (metrics.md "Texture").
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from ..geometry.cameras import Camera

__all__ = ["RenderSet", "load_render_set", "load_cameras", "load_line_ink", "load_depth", "load_surface", "canny_ink",
           "stage2_line_targets", "texture_lines", "render_texture_lines", "with_texture_lines", "TEXTURE_SIGMA_PX", "TEXTURE_LOW", "TEXTURE_HIGH",
           "TEXTURE_INSET_PX"]

#: texture lines of metrics.md ("Texture"): Canny sigma (px), hysteresis thresholds on [0, 1] values, and how far
#: inside the silhouette (px) a line pixel must lie
TEXTURE_SIGMA_PX, TEXTURE_LOW, TEXTURE_HIGH, TEXTURE_INSET_PX = 2.0, 0.04, 0.1, 2.0


@dataclass
class RenderSet:
    """Everything rendered for one list of views.

    Attributes:
        cameras: V cameras (all at the same resolution R).
        freestyle: (V, 1, R, R) ink in [0, 1] (1 = line) or None.
        freestyle_visible: (V, 1, R, R) ink of the visible lines only (hidden lines off) or None.
        surface: (V, 3, R, R) RGB in [0, 1] or None.
        depth: (V, R, R) planar depth (inf = background) or None.
        albedo: (V, 3, R, R) RGB in [0, 1], the unlit base colour (white background), or None.
        albedo_mask: (V, R, R) bool, where the albedo render sees the surface (its alpha), or None.
    """

    cameras: list[Camera]
    freestyle: torch.Tensor | None
    surface: torch.Tensor | None
    depth: torch.Tensor | None
    freestyle_visible: torch.Tensor | None = None
    albedo: torch.Tensor | None = None
    albedo_mask: torch.Tensor | None = None

    @property
    def res(self) -> int:
        return self.cameras[0].res


def _meta(folder: Path) -> dict:
    p = folder / "cameras.json"
    if not p.is_file():
        raise FileNotFoundError(f"{p} not found (not a render folder?)")
    return json.loads(p.read_text())


def _names(folder: Path, sub: str, ext: str) -> list[Path]:
    n = len(_meta(folder)["cameras"])
    paths = [folder / sub / f"{i:04d}.{ext}" for i in range(n)]
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"{folder / sub}: {len(missing)} of {n} views missing (first {missing[0]})")
    return paths


def load_cameras(folder: str | Path) -> list[Camera]:
    """The cameras of a render folder, in view order."""
    return [Camera.from_dict(c) for c in _meta(Path(folder))["cameras"]]


def load_line_ink(folder: str | Path, kind: str = "freestyle") -> np.ndarray:
    """Line images of one kind (``freestyle`` or ``freestyle_visible``) as ink (V, 1, R, R) float32
    (ink = 1 - gray / 255: 1 = black line, 0 = white paper)."""
    paths = _names(Path(folder), kind, "png")
    gray = np.stack([np.asarray(Image.open(p).convert("L"), dtype=np.float32) for p in paths])
    return (1.0 - gray / 255.0)[:, None].astype(np.float32)


def load_depth(folder: str | Path) -> np.ndarray:
    """Depth maps (V, R, R) float32, planar depth along the view axis, ``inf`` = background."""
    return np.stack([np.load(p) for p in _names(Path(folder), "depth", "npy")]).astype(np.float32)


def read_albedo(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """One albedo render (RGBA PNG, transparent background): (R, R, 3) float32 RGB in [0, 1] on white and its
    (R, R) bool surface mask (alpha > 0.5)."""
    rgba = np.asarray(Image.open(path).convert("RGBA"), dtype=np.float32) / 255.0
    a = rgba[..., 3:]
    return (rgba[..., :3] * a + (1.0 - a)).astype(np.float32), rgba[..., 3] > 0.5


def load_albedo(folder: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Albedo renders: (V, 3, R, R) float32 RGB in [0, 1] on white and the (V, R, R) bool surface masks."""
    pairs = [read_albedo(p) for p in _names(Path(folder), "albedo", "png")]
    rgb = np.stack([p[0] for p in pairs]).transpose(0, 3, 1, 2).copy()
    return rgb, np.stack([p[1] for p in pairs])


def load_surface(folder: str | Path, kind: str = "surface") -> np.ndarray:
    """Surface renders (V, 3, R, R) float32 RGB in [0, 1]."""
    paths = _names(Path(folder), kind, "png")
    rgb = np.stack([np.asarray(Image.open(p).convert("RGB"), dtype=np.float32) for p in paths])
    return (rgb / 255.0).transpose(0, 3, 1, 2).copy()


def load_render_set(folder: str | Path) -> RenderSet:
    """Load a render folder written by :func:`pipeline.render.render_views` (every kind it holds)."""
    folder = Path(folder)
    cams = load_cameras(folder)
    fs = torch.from_numpy(load_line_ink(folder, "freestyle")) if (folder / "freestyle").is_dir() else None
    fv = torch.from_numpy(load_line_ink(folder, "freestyle_visible")) \
        if (folder / "freestyle_visible").is_dir() else None
    sf = torch.from_numpy(load_surface(folder)) if (folder / "surface").is_dir() else None
    dp = torch.from_numpy(load_depth(folder)) if (folder / "depth").is_dir() else None
    ab = am = None
    if (folder / "albedo").is_dir():
        rgb, mask = load_albedo(folder)
        ab, am = torch.from_numpy(rgb), torch.from_numpy(mask)
    return RenderSet(cams, fs, sf, dp, fv, ab, am)


def canny_ink(rgb: torch.Tensor, *, sigma: float = 1.5, low: float = 0.05, high: float = 0.15) -> torch.Tensor:
    """Canny edges of surface renders as ink maps.

    Args:
        rgb: (V, 3, H, W) in [0, 1].
        sigma: Gaussian sigma of the Canny detector (pixels).
        low, high: hysteresis thresholds on the gradient magnitude of the [0, 1] grey image.

    Returns:
        (V, 1, H, W) float32, 1 on edge pixels.
    """
    from skimage.feature import canny

    grey = (0.299 * rgb[:, 0] + 0.587 * rgb[:, 1] + 0.114 * rgb[:, 2]).numpy()
    edges = [canny(g, sigma=sigma, low_threshold=low, high_threshold=high) for g in grey]
    return torch.from_numpy(np.stack(edges).astype(np.float32))[:, None]


def stage2_line_targets(renders: RenderSet, *, sigma: float = 1.5, low: float = 0.05,
                        high: float = 0.15) -> torch.Tensor:
    """Stage-II line targets for the weight-free loss: Freestyle lines united with Canny edges of the
    surface render, so texture features (spots, seams, eyes) become targets. (V, 1, R, R)."""
    if renders.surface is None:
        raise ValueError("stage-II line targets need surface renders")
    edges = canny_ink(renders.surface, sigma=sigma, low=low, high=high)
    if renders.freestyle is None:
        return edges
    return torch.maximum(renders.freestyle, edges)


def texture_lines(albedo: np.ndarray, mask: np.ndarray, *, sigma: float = TEXTURE_SIGMA_PX, low: float = TEXTURE_LOW,
                  high: float = TEXTURE_HIGH, inset_px: float = TEXTURE_INSET_PX) -> np.ndarray:
    """The texture lines of albedo renders (metrics.md "Texture"; its values are the defaults).

    The union of the Canny edges of the luminance and of each RGB channel, smoothed over the visible surface only
    (skimage's masked Canny: the white background does not bleed in), kept where the surface is visible and more
    than ``inset_px`` px inside its outline (the silhouette is a line of the geometry, not of the texture).

    Args:
        albedo: (V, R, R, 3) float RGB in [0, 1] (numpy or torch), the unlit base colour.
        mask: (V, R, R) bool, the visible surface (finite depth).
        sigma: Canny Gaussian sigma in pixels. low, high: hysteresis thresholds on [0, 1] values.
        inset_px: lines closer than this (Euclidean px, from outside pixels) to the outline are dropped.

    Returns:
        (V, R, R) bool, True on texture-line pixels.
    """
    from scipy.ndimage import distance_transform_edt
    from skimage.feature import canny

    from ..checks import check_shape

    a = np.asarray(albedo.detach().cpu().numpy() if hasattr(albedo, "detach") else albedo, dtype=np.float64)
    m = np.asarray(mask.detach().cpu().numpy() if hasattr(mask, "detach") else mask).astype(bool)
    check_shape(a, ["V", "R", "R", "3"], "albedo")
    check_shape(m, [str(d) for d in a.shape[:3]], "mask")
    lum = 0.299 * a[..., 0] + 0.587 * a[..., 1] + 0.114 * a[..., 2]
    out = np.zeros(m.shape, dtype=bool)
    for v in range(len(a)):
        if not m[v].any():
            continue
        inside = distance_transform_edt(np.pad(m[v], 1))[1:-1, 1:-1] > inset_px  # the image border is outside
        for img in (lum[v], a[v, ..., 0], a[v, ..., 1], a[v, ..., 2]):
            out[v] |= canny(img, sigma=sigma, low_threshold=low, high_threshold=high, mask=m[v])
        out[v] &= inside
    return out


def render_texture_lines(renders: RenderSet, r) -> np.ndarray | None:
    """The texture lines of a render set's albedo renders with the ``render.texture_*`` settings ``r`` (a
    :class:`pipeline.config.schema.RenderConfig`), visible surface = finite depth: (V, R, R) float32 ink (1 on a
    texture-line pixel), or None without albedo renders (a mesh without an appearance) or depth maps."""
    if renders.albedo is None or renders.depth is None:
        return None
    mask = np.isfinite(renders.depth.numpy())
    lines = texture_lines(renders.albedo.permute(0, 2, 3, 1).numpy(), mask, sigma=r.texture_sigma,
                          low=r.texture_low, high=r.texture_high, inset_px=r.texture_inset_px)
    return lines.astype(np.float32)


#: the texture lines of a render set's albedo renders at the metric's settings, written beside them by the render stage
TEXTURE_LINES_FILE = "texture_lines.npz"


def write_metric_texture_lines(folder: str | Path) -> np.ndarray:
    """The texture lines of a render folder's albedo renders at metrics.md's settings (:func:`texture_lines`'
    defaults; the surface mask is the albedo's alpha), saved (bit-packed) as :data:`TEXTURE_LINES_FILE` in
    ``folder``, so that the evaluation reads them instead of finding them again: (V, R, R) bool."""
    from ..io.atomic import atomic_write_bytes

    rgb, mask = load_albedo(folder)
    lines = texture_lines(rgb.transpose(0, 2, 3, 1), mask)
    import io

    buf = io.BytesIO()
    np.savez(buf, bits=np.packbits(lines, axis=-1), shape=np.asarray(lines.shape))
    atomic_write_bytes(Path(folder) / TEXTURE_LINES_FILE, buf.getvalue())
    return lines


def load_metric_texture_lines(folder: str | Path) -> np.ndarray | None:
    """(V, R, R) bool texture lines saved by :func:`write_metric_texture_lines`, or None where there are none."""
    path = Path(folder) / TEXTURE_LINES_FILE
    if not path.is_file():
        return None
    with np.load(path) as d:
        shape = tuple(int(x) for x in d["shape"])
        return np.unpackbits(d["bits"], axis=-1, count=shape[-1]).astype(bool).reshape(shape)


def with_texture_lines(lines: torch.Tensor, texture: np.ndarray | None) -> torch.Tensor:
    """Line ink (V, 1, R, R) united (max) with texture-line ink (V, R, R); ``lines`` itself without texture."""
    if texture is None:
        return lines
    return torch.maximum(lines, torch.from_numpy(np.asarray(texture, dtype=np.float32))[:, None].to(lines))
