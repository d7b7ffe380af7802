"""Where a surface's colour changes, on the surface itself: the edges of its appearance (texture image through the
UVs, per-vertex colours, materials' solid colours) as points in the normalised frame.

This is the definition ``texture_recall`` counts (``shared/notes/metrics.md``, "Texture", binding;
:mod:`pipeline.evaluate.texture`) and what the texture strokes draw (:mod:`pipeline.stages.texture`): the Canny
edges of the texture image (luminance and each channel, sigma 2 px per 1024 px of image side, thresholds
0.04 / 0.1, in texels some triangle covers and at least 3 texels from a chart border) mapped through the UVs onto
every face whose UV triangle holds the texel (mirrored and repeated charts share texels), plus the midpoints of
mesh edges along which the vertex colours or the faces' solid colours (an atlas's colour tiles: faces whose UV
triangle has no area) differ by more than 0.1 in some channel; thinned to one point per 0.005 voxel.

Colours are sRGB-encoded in [0, 1] like pixels (textures and ``colors`` multiply). Numpy, scipy, scikit-image.
"""

from __future__ import annotations

import numpy as np

__all__ = ["EDGE_SIGMA_PER_1024", "EDGE_LOW", "EDGE_HIGH", "CHART_MARGIN", "COLOR_STEP", "VOXEL",
           "texture_edge_points", "unit_colours"]

EDGE_SIGMA_PER_1024 = 2.0   # Canny sigma of a texture image: 2 px per 1024 px of its side
EDGE_LOW, EDGE_HIGH = 0.04, 0.1
CHART_MARGIN = 3.0          # texels from a chart border (an uncovered texel)
COLOR_STEP = 0.1            # a vertex / material colour border: a channel differs by more than this
VOXEL = 0.005               # thinning: one point per voxel of this side (normalised frame)
_SOLID_AREA = 1e-3          # a UV triangle under this many texels^2 is a solid colour (an atlas colour tile)
_STRIP_ROWS = 512           # texel rows per strip of the Canny pass (a 4096-wide strip's float64 array: 17 MB)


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
    return np.asarray(img, dtype=np.int32)      # 4 bytes a texel: a 4096^2 atlas's map is 64 MB, not 128


def _covering_faces(tri: np.ndarray, use: np.ndarray, p: np.ndarray, cell: float = 8.0
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Every (point, face) pair with the 2D point ``p`` (K, 2) inside (or on) the UV triangle ``tri`` (F, 3, 2) of
    a face with ``use`` (F,) set: (point indices, face indices). Points are bucketed in square cells of ``cell``
    texels and each face tests the points of the cells its bounding box touches."""
    if len(p) == 0 or not use.any():
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    c = np.floor(p / cell).astype(np.int64)
    nx, ny = int(c[:, 0].max()) + 1, int(c[:, 1].max()) + 1
    key = c[:, 1] * nx + c[:, 0]
    order = np.argsort(key, kind="stable")
    skey = key[order]
    faces = np.flatnonzero(use)
    lo = np.clip(np.floor(tri[faces].min(axis=1) / cell).astype(np.int64), 0, [nx - 1, ny - 1])
    hi = np.clip(np.floor(tri[faces].max(axis=1) / cell).astype(np.int64), 0, [nx - 1, ny - 1])
    # faces entirely outside the points' grid touch nothing
    inside = (tri[faces].max(axis=1) >= 0).all(axis=1) & (tri[faces].min(axis=1) / cell < [nx, ny]).all(axis=1)
    faces, lo, hi = faces[inside], lo[inside], hi[inside]
    span = hi - lo + 1
    n_cells = span[:, 0] * span[:, 1]
    fc = np.repeat(np.arange(len(faces)), n_cells)
    r = np.arange(len(fc)) - np.repeat(np.cumsum(n_cells) - n_cells, n_cells)
    ckey = (lo[fc, 1] + r // span[fc, 0]) * nx + lo[fc, 0] + r % span[fc, 0]
    a, b = np.searchsorted(skey, ckey, "left"), np.searchsorted(skey, ckey, "right")
    n_pts = b - a
    pair_f = np.repeat(fc, n_pts)
    pair_k = order[np.repeat(a, n_pts) + np.arange(n_pts.sum()) - np.repeat(np.cumsum(n_pts) - n_pts, n_pts)]
    t = tri[faces[pair_f]]
    v0, v1, v2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0], p[pair_k] - t[:, 0]
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    ok = np.abs(den) > 1e-12
    den = np.where(ok, den, 1.0)
    l1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    l2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    hit = ok & (l1 >= -1e-9) & (l2 >= -1e-9) & (l1 + l2 <= 1.0 + 1e-9)
    return pair_k[hit], faces[pair_f[hit]]


def unit_colours(x: np.ndarray) -> np.ndarray:
    """Texel values as float64 colours in [0, 1]: uint8 ones (0..255, as a texture file holds them) divided by 255,
    float ones as they are. The same numbers as converting the whole image first: each texel is divided alone."""
    return x.astype(np.float64) / 255.0 if x.dtype == np.uint8 else x.astype(np.float64)


def _channel(strip: np.ndarray, c: int) -> np.ndarray:
    """Canny channel ``c`` of a strip of image rows (h, W, 3+): 0 luminance, 1..3 R, G, B, as (h, W) float64."""
    if c:
        return np.ascontiguousarray(unit_colours(strip[..., c - 1]))
    r, g, b = (unit_colours(strip[..., k]) for k in range(3))
    return 0.299 * r + 0.587 * g + 0.114 * b


def _canny_marks(image: np.ndarray, covered: np.ndarray, sigma: float) -> np.ndarray | None:
    """(H, W) uint8: bit c (c = 0 luminance, 1..3 R, G, B) set where channel c's Canny (scikit-image's, ``mask`` =
    ``covered``) keeps a local maximum >= EDGE_LOW, bit 4 + c where it is also >= EDGE_HIGH; None where this
    scikit-image has not the step it is made of.

    The same numbers as ``canny`` on the whole image, made in strips of rows with a halo wider than every filter
    reaches (the Gaussian's truncation radius, the Sobel, the suppression's neighbours), so no full-size float
    image exists (a 4096^2 one is 134 MB); the mask's Gaussian (the bleed-over) is made once for the 4 channels."""
    try:
        from skimage.feature._canny_cy import _nonmaximum_suppression_bilinear as suppress
    except ImportError:  # pragma: no cover - another scikit-image: the caller runs canny on the whole image
        return None
    from scipy import ndimage as ndi

    H, W = covered.shape
    halo = int(4.0 * sigma + 0.5) + 4               # gaussian truncate 4 (canny's), + Sobel + suppression + margin
    step = _STRIP_ROWS
    marks = np.zeros((H, W), np.uint8)
    square = ndi.generate_binary_structure(2, 2)
    gauss = dict(sigma=sigma, mode="constant", cval=0.0, truncate=4.0)
    for a in range(0, H, step):
        b = min(H, a + step)
        lo, hi = max(0, a - halo), min(H, b + halo)
        m = covered[lo:hi]
        if not m[a - lo:b - lo].any():             # no covered texel: the eroded mask suppresses every one
            continue
        eroded = ndi.binary_erosion(m, square, border_value=0)
        bleed = ndi.gaussian_filter(m.astype(np.float64), **gauss)
        bleed += np.finfo(np.float64).eps
        for c in range(4):
            smoothed = ndi.gaussian_filter(np.where(m, _channel(image[lo:hi], c), 0.0), **gauss)
            smoothed /= bleed
            jsobel = ndi.sobel(smoothed, axis=1)
            isobel = ndi.sobel(smoothed, axis=0)
            del smoothed
            magnitude = isobel * isobel
            magnitude += jsobel * jsobel
            np.sqrt(magnitude, out=magnitude)
            kept = suppress(isobel, jsobel, magnitude, eroded, EDGE_LOW)[a - lo:b - lo]
            marks[a:b] |= ((kept > 0).view(np.uint8) << c) | ((kept >= EDGE_HIGH).view(np.uint8) << (4 + c))
    return marks


def _image_edges(image: np.ndarray, covered: np.ndarray) -> np.ndarray:
    """(H, W) bool: Canny edges (luminance and each channel) in covered texels >= CHART_MARGIN from a border.

    ``image`` (H, W, 3+) uint8 (0..255) or float in [0, 1]."""
    from scipy.ndimage import binary_erosion, label
    from skimage.feature import canny

    H, W = covered.shape
    sigma = EDGE_SIGMA_PER_1024 * max(H, W) / 1024.0
    out = np.zeros((H, W), dtype=bool)
    marks = _canny_marks(image, covered, sigma)
    for c in range(4):
        if marks is None:  # pragma: no cover - the whole image at once (the same edges)
            out |= canny(_channel(image, c), sigma=sigma, low_threshold=EDGE_LOW, high_threshold=EDGE_HIGH,
                         mask=covered)
            continue
        # canny's hysteresis: the 8-connected components of the local maxima >= low that hold one >= high
        labels, count = label(marks & np.uint8(1 << c), np.ones((3, 3), bool))
        if count:
            good = np.zeros(count + 1, bool)
            good[np.unique(labels[marks & np.uint8(16 << c) > 0])] = True
            out |= good[labels]
        del labels
    # (distance between texel centres: > 3 leaves at least 3 whole texels between an edge texel and the border);
    # the texels farther than the margin from every uncovered one are the erosion by the disc of that radius, the
    # same set as a distance transform's > margin at a bit per texel instead of eight bytes
    r = int(np.floor(CHART_MARGIN))
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
    inner = binary_erosion(np.pad(covered, 1), structure=dy * dy + dx * dx <= CHART_MARGIN ** 2, border_value=0)
    return out & inner[1:-1, 1:-1]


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
    """(K, 3) nearest-texel colours in [0, 1] at texel coordinates (K, 2) of ``image`` (H, W, 3+)."""
    H, W = image.shape[:2]
    j = np.clip(np.floor(xy[:, 0]).astype(np.int64), 0, W - 1)
    i = np.clip(np.floor(xy[:, 1]).astype(np.int64), 0, H - 1)
    return unit_colours(image[i, j, :3])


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
        uv: (N, 2) per-vertex UVs (v up) or None; image: (H, W, 3) the texture or atlas, uint8 (0..255, read as
            / 255) or float in [0, 1], or None.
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
        img = np.asarray(image)                     # uint8 or float: converted a strip / a texel at a time
        H, W = img.shape[:2]
        tri = _face_uv_px(np.asarray(uv, np.float64), F, W, H)
        d1, d2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        solid = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) < _SOLID_AREA
        fid = _face_id_map(tri, W, H, solid)
        edges = _image_edges(img, fid > 0)
        ii, jj = np.nonzero(edges)
        if len(ii):
            centre = np.stack([jj + 0.5, ii + 0.5], axis=1)
            k, f = _covering_faces(tri, ~solid, centre)
            # an edge texel on every face whose UV triangle holds it (mirrored or repeated charts share texels);
            # one whose centre no triangle holds (PIL fills a polygon's outline too): the id map's face
            miss = np.setdiff1d(np.arange(len(ii)), k)
            k, f = np.concatenate([k, miss]), np.concatenate([f, fid[ii[miss], jj[miss]] - 1])
            w = _barycentric(centre[k], tri[f])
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
