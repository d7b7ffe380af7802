"""The texture metrics of ``shared/notes/metrics.md`` ("Texture", binding).

* :func:`texture_edge_points` - where the surface's colour changes, on the surface itself: the Canny edges of
  the texture image (luminance and each channel, sigma 2 px per 1024 px of image side, thresholds 0.04 / 0.1, in
  texels some triangle covers and at least 3 texels from a chart border) mapped through the UVs, plus the
  midpoints of mesh edges along which the vertex colours or the faces' solid colours (an atlas's colour tiles:
  faces whose UV triangle has no area) differ by more than 0.1 in some channel; thinned to one point per 0.005
  voxel of the normalised frame.
* :func:`texture_recall` - the share of those points within 0.02 of the curves.
* :func:`texture_line_scores` - ``line_precision_texture`` / ``line_recall_texture`` (B = the texture lines of
  the novel views' albedo renders, :func:`pipeline.render.targets.texture_lines`) and ``line_*_all`` (B = the
  visible Freestyle lines united with them), at 4 px, A = the visible curve ink.

Colours are sRGB-encoded in [0, 1] like pixels (textures and ``colors`` multiply).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

__all__ = ["EDGE_SIGMA_PER_1024", "EDGE_LOW", "EDGE_HIGH", "CHART_MARGIN", "COLOR_STEP", "VOXEL", "RECALL_RADIUS",
           "CURVE_SAMPLES", "texture_edge_points", "texture_recall", "texture_line_scores", "clean_appearance",
           "NO_APPEARANCE"]

EDGE_SIGMA_PER_1024 = 2.0   # Canny sigma of a texture image: 2 px per 1024 px of its side
EDGE_LOW, EDGE_HIGH = 0.04, 0.1
CHART_MARGIN = 3.0          # texels from a chart border (an uncovered texel)
COLOR_STEP = 0.1            # a vertex / material colour border: a channel differs by more than this
VOXEL = 0.005               # thinning: one point per voxel of this side (normalised frame)
RECALL_RADIUS = 0.02
CURVE_SAMPLES = 256         # samples per curve (at least)
#: why the texture metrics are null for a mesh without an appearance
NO_APPEARANCE = "the mesh has no appearance (no texture, material or vertex colours): no texture metrics"
_SOLID_AREA = 1e-3          # a UV triangle under this many texels^2 is a solid colour (an atlas colour tile)


def _thin(points: np.ndarray, voxel: float = VOXEL) -> np.ndarray:
    """(P, 3) -> one point (the first) per occupied voxel of side ``voxel``."""
    if len(points) == 0:
        return np.zeros((0, 3))
    _, first = np.unique(np.floor(points / voxel).astype(np.int64), axis=0, return_index=True)
    return points[np.sort(first)]


def _face_uv_px(uv: np.ndarray, F: np.ndarray, W: int, H: int) -> np.ndarray:
    """(F, 3, 2) texel coordinates (x = column, y = row down; texel (i, j) has centre (j + 0.5, i + 0.5)) of each
    face's corners, a repeated texture's faces shifted into the first repeat."""
    fuv = uv[F]
    fuv = fuv - np.floor(fuv.min(axis=1, keepdims=True) + 1e-9)
    return np.stack([fuv[..., 0] * W, (1.0 - fuv[..., 1]) * H], axis=-1)


def _face_id_map(tri: np.ndarray, W: int, H: int, solid: np.ndarray) -> np.ndarray:
    """(H, W) int: 1 + the index of a face whose UV triangle covers the texel (0: none), solid faces left out."""
    from PIL import Image, ImageDraw

    img = Image.new("I", (W, H), 0)
    draw = ImageDraw.Draw(img)
    for f in np.flatnonzero(~solid):
        t = tri[f] - 0.5  # PIL puts pixel centres at integer coordinates
        draw.polygon([(float(t[0, 0]), float(t[0, 1])), (float(t[1, 0]), float(t[1, 1])),
                      (float(t[2, 0]), float(t[2, 1]))], fill=int(f) + 1)
    return np.asarray(img, dtype=np.int64)


def _image_edges(image: np.ndarray, covered: np.ndarray) -> np.ndarray:
    """(H, W) bool: Canny edges (luminance and each channel) in covered texels >= CHART_MARGIN from a border."""
    from scipy.ndimage import distance_transform_edt
    from skimage.feature import canny

    H, W = covered.shape
    sigma = EDGE_SIGMA_PER_1024 * max(H, W) / 1024.0
    lum = 0.299 * image[..., 0] + 0.587 * image[..., 1] + 0.114 * image[..., 2]
    out = np.zeros((H, W), dtype=bool)
    for ch in (lum, image[..., 0], image[..., 1], image[..., 2]):
        out |= canny(ch, sigma=sigma, low_threshold=EDGE_LOW, high_threshold=EDGE_HIGH, mask=covered)
    # (distance between texel centres: > 3 leaves at least 3 whole texels between an edge texel and the border)
    return out & (distance_transform_edt(np.pad(covered, 1))[1:-1, 1:-1] > CHART_MARGIN)


def _barycentric(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(K, 3) barycentric coordinates of 2D points (K, 2) in triangles (K, 3, 2), clipped into the triangle."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    den = np.where(np.abs(den) < 1e-12, 1e-12, den)
    l1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    l2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    w = np.clip(np.stack([1.0 - l1 - l2, l1, l2], axis=1), 0.0, None)
    return w / np.maximum(w.sum(axis=1, keepdims=True), 1e-12)


def _sample(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(K, 3) nearest-texel colours at texel coordinates (K, 2)."""
    H, W = image.shape[:2]
    j = np.clip(np.floor(xy[:, 0]).astype(np.int64), 0, W - 1)
    i = np.clip(np.floor(xy[:, 1]).astype(np.int64), 0, H - 1)
    return image[i, j]


def _colour_edges(V: np.ndarray, F: np.ndarray, corner: np.ndarray, mid_colour: np.ndarray,
                  pairs_ok: np.ndarray) -> np.ndarray:
    """Midpoints (P, 3) of mesh edges along which the colour changes by more than COLOR_STEP in some channel.

    Args:
        corner: (F, 3, 3) colour of each face corner (vertex colour x the face's solid colour).
        mid_colour: (F, 3, 3) the colour of each face at the midpoint of its edge k (corners k, k+1).
        pairs_ok: (F,) bool, faces whose colour across a shared edge is compared (the solid / uncoloured ones;
            two image faces meet at a UV seam, which the image edges cover).
    """
    k0, k1 = np.array([0, 1, 2]), np.array([1, 2, 0])
    mids = 0.5 * (V[F[:, k0]] + V[F[:, k1]])                       # (F, 3, 3)
    inside = (np.abs(corner[:, k0] - corner[:, k1]) > COLOR_STEP).any(axis=-1)  # a gradient along the edge
    out = [mids[inside]]
    # the same geometric edge in two faces (vertices welded by position: colour seams split them)
    _, pos_id = np.unique(V, axis=0, return_inverse=True)
    w = pos_id.reshape(-1)[F]
    a, b = np.minimum(w[:, k0], w[:, k1]).ravel(), np.maximum(w[:, k0], w[:, k1]).ravel()
    order = np.lexsort((b, a))
    a, b = a[order], b[order]
    same = (a[1:] == a[:-1]) & (b[1:] == b[:-1])
    i, j = order[:-1][same], order[1:][same]                       # flat (face * 3 + k) of both sides
    fi, fj = i // 3, j // 3
    keep = pairs_ok[fi] | pairs_ok[fj]
    cm = mid_colour.reshape(-1, 3)
    differ = keep & (np.abs(cm[i] - cm[j]) > COLOR_STEP).any(axis=-1)
    out.append(mids.reshape(-1, 3)[i[differ]])
    return np.concatenate(out)


def texture_edge_points(V: np.ndarray, F: np.ndarray, uv: np.ndarray | None = None, image: np.ndarray | None = None,
                        colors: np.ndarray | None = None) -> np.ndarray:
    """Where the surface's colour changes (metrics.md "Texture", ``texture_recall``'s points).

    Args:
        V: (N, 3) vertices in the normalised frame; F: (M, 3) faces.
        uv: (N, 2) per-vertex UVs (v up) or None; image: (H, W, 3) float in [0, 1] (the texture or atlas) or None.
        colors: (N, 3) per-vertex colours in [0, 1] (sRGB-encoded, multiplied with the texture) or None.

    Returns:
        (P, 3) points on the surface, one per 0.005 voxel: texture-image edges through the UVs (barycentric), and
        the midpoints of edges between differing vertex colours or faces' solid colours. (0, 3) when none.
    """
    V, F = np.asarray(V, np.float64), np.asarray(F, np.int64)
    M = len(F)
    pts = [np.zeros((0, 3))]
    corner = np.ones((M, 3, 3)) if colors is None else np.asarray(colors, np.float64)[F]
    mid_colour = 0.5 * (corner + corner[:, [1, 2, 0]])
    pairs_ok = np.ones(M, dtype=bool)
    textured = uv is not None and image is not None
    if textured:
        img = np.asarray(image, np.float64)[..., :3]
        H, W = img.shape[:2]
        tri = _face_uv_px(np.asarray(uv, np.float64), F, W, H)
        d1, d2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        solid = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) < _SOLID_AREA
        fid = _face_id_map(tri, W, H, solid)
        edges = _image_edges(img, fid > 0)
        ii, jj = np.nonzero(edges)
        if len(ii):
            f = fid[ii, jj] - 1
            w = _barycentric(np.stack([jj + 0.5, ii + 0.5], axis=1), tri[f])
            pts.append(np.einsum("kc,kcd->kd", w, V[F[f]]))
        # solid faces: one colour each (the tile at their UV); image faces: the texel at each edge's midpoint
        face_col = _sample(img, tri.mean(axis=1))                   # (M, 3): a solid face's one colour
        corner[solid] *= face_col[solid][:, None]
        mid_uv = 0.5 * (tri + tri[:, [1, 2, 0]])
        tex_mid = _sample(img, mid_uv.reshape(-1, 2)).reshape(M, 3, 3)
        mid_colour = np.where(solid[:, None, None], face_col[:, None] * mid_colour, tex_mid * mid_colour)
        pairs_ok = solid
    if colors is not None or (textured and pairs_ok.any()):
        pts.append(_colour_edges(V, F, corner, mid_colour, pairs_ok))
    return _thin(np.concatenate(pts))


def clean_appearance(clean_dir: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None,
                                               np.ndarray | None]:
    """(V, F, uv, image (H, W, 3) float in [0, 1], colors) of the full-resolution cleaned mesh in ``clean_dir``."""
    from PIL import Image

    with np.load(Path(clean_dir) / "mesh.npz") as d:
        V, F = d["vertices"], d["faces"]
        uv = d["uv"] if "uv" in d.files else None
        colors = d["colors"] if "colors" in d.files else None
    tex = Path(clean_dir) / "texture.png"
    image = np.asarray(Image.open(tex).convert("RGB"), np.float64) / 255.0 if tex.is_file() and uv is not None \
        else None
    return V, F, uv, image, colors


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
