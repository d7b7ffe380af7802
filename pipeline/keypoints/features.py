"""Per-vertex geometric and appearance features: the keypoint features when no CLIP weights are there.

Groups (each scaled to unit total variance, then multiplied by its weight, ``keypoints.geometric_weights``):

* ``normal``: area-weighted vertex normal, computed on the mesh welded by position (seams do not split it);
* ``curvature``: signed mean-curvature proxy, the uniform Laplacian of the position along the normal,
  divided by the mean edge length at the vertex;
* ``colour``: the texture colour at the vertex's UV (bilinear; OBJ convention, v up), or its own colour (a mesh
  with per-vertex colours); meshes with an appearance only;
* ``evidence``: the highest line-evidence stability within 0.03 of the vertex (where that stage ran);
* ``position``: the vertex position (keeps clusters spatially coherent).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from ..checks import check_shape

__all__ = ["GROUPS", "vertex_normals", "curvature", "texture_colours", "evidence_stability", "geometric_features"]

GROUPS = ("normal", "curvature", "colour", "evidence", "position")


def _welded(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from ..geometry.distance import weld_by_position

    uniq, fw = weld_by_position(vertices, faces)
    _, inv = np.unique(np.asarray(vertices, dtype=np.float64), axis=0, return_inverse=True)
    return uniq, fw, inv.reshape(-1)


def vertex_normals(vertices, faces) -> np.ndarray:
    """(V, 3) unit area-weighted normals (welded by position)."""
    uniq, fw, inv = _welded(vertices, faces)
    fn = np.cross(uniq[fw[:, 1]] - uniq[fw[:, 0]], uniq[fw[:, 2]] - uniq[fw[:, 0]])  # length = 2 * area
    n = np.zeros_like(uniq)
    for j in range(3):
        np.add.at(n, fw[:, j], fn)
    n /= np.linalg.norm(n, axis=1, keepdims=True).clip(1e-12)
    return n[inv]


def curvature(vertices, faces) -> np.ndarray:
    """(V,) signed mean-curvature proxy: ``<L(v), n> / mean edge length`` (L = uniform Laplacian)."""
    from scipy.sparse import coo_matrix

    uniq, fw, inv = _welded(vertices, faces)
    e = np.concatenate([fw[:, [0, 1]], fw[:, [1, 2]], fw[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    e = np.concatenate([e, e[:, ::-1]])
    n = len(uniq)
    adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    deg = np.asarray(adj.sum(1)).ravel().clip(1)
    lap = adj @ uniq / deg[:, None] - uniq
    length = np.linalg.norm(uniq[e[:, 0]] - uniq[e[:, 1]], axis=1)
    mean_len = np.bincount(e[:, 0], weights=length, minlength=n) / deg
    normals = vertex_normals(uniq, fw)
    return (-(lap * normals).sum(1) / mean_len.clip(1e-12))[inv]


def texture_colours(uv: np.ndarray, image) -> np.ndarray:
    """(V, 3) RGB in [0, 1] of ``image`` (PIL image or (H, W, 3) array) at per-vertex UVs (bilinear, v up,
    repeating outside [0, 1])."""
    check_shape(uv, ["V", "2"], "uv")
    img = np.asarray(image.convert("RGB") if hasattr(image, "convert") else image)[..., :3]  # kept as it is: a
    # 4096^2 photo is 400 MB as float64
    H, W = img.shape[:2]
    u, v = (np.asarray(uv[:, k], dtype=np.float64) for k in (0, 1))
    u = np.where((u >= 0) & (u <= 1), u, u % 1.0)  # repeat outside [0, 1]; 1.0 itself is the last texel
    v = np.where((v >= 0) & (v <= 1), v, v % 1.0)
    x, y = u * W - 0.5, (1.0 - v) * H - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]

    def at(yy, xx):  # only the texels sampled become floats (the same values as the whole image's / 255)
        return np.asarray(img[np.clip(yy, 0, H - 1), np.clip(xx, 0, W - 1)], dtype=np.float64) / 255.0

    return ((1 - fy) * ((1 - fx) * at(y0, x0) + fx * at(y0, x0 + 1))
            + fy * ((1 - fx) * at(y0 + 1, x0) + fx * at(y0 + 1, x0 + 1)))


def evidence_stability(vertices, points: np.ndarray, stability: np.ndarray, radius: float = 0.03) -> np.ndarray:
    """(V,) the highest stability of the evidence points within ``radius`` of each vertex (0 if none)."""
    from scipy.spatial import cKDTree

    v = np.asarray(vertices, dtype=np.float64)
    if len(points) == 0:
        return np.zeros(len(v))
    tree = cKDTree(np.asarray(points, dtype=np.float64))
    st = np.asarray(stability, dtype=np.float64)
    out = np.zeros(len(v))
    for i, near in enumerate(tree.query_ball_point(v, radius)):
        if near:
            out[i] = st[near].max()
    return out


def geometric_features(vertices, faces, *, uv: np.ndarray | None = None, texture=None,
                       evidence: dict | None = None, weights: Sequence[float] = (1, 1, 1, 1, 1),
                       colors: np.ndarray | None = None) -> tuple[np.ndarray, list[str]]:
    """``(features (V, D) float32, groups used)``; see the module docstring. ``colour`` is the texture's at the
    UVs, else the per-vertex ``colors`` (V, 3 or 4) in [0, 1]. A group with weight 0, or whose input is missing
    (no appearance, no evidence), is left out."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    w = dict(zip(GROUPS, (float(x) for x in weights)))
    parts: list[np.ndarray] = []
    used: list[str] = []

    def add(name: str, x) -> None:
        if w[name] <= 0:
            return
        x = np.asarray(x, dtype=np.float64).reshape(len(v), -1)
        x = x - x.mean(0)
        var = float((x ** 2).sum(1).mean())
        parts.append(w[name] * x / np.sqrt(var) if var > 1e-12 else x)
        used.append(name)

    add("normal", vertex_normals(v, f))
    add("curvature", curvature(v, f))
    if uv is not None and texture is not None:
        add("colour", texture_colours(uv, texture))
    elif colors is not None:
        add("colour", np.asarray(colors, dtype=np.float64)[:, :3])
    if evidence is not None and len(evidence.get("points", ())):
        add("evidence", evidence_stability(v, evidence["points"], evidence["stability"]))
    add("position", v)
    if not parts:
        raise ValueError("no geometric feature group has a positive weight and an input")
    return np.concatenate(parts, axis=1).astype(np.float32), used
