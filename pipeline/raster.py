"""Differentiable anti-aliased stroke rasterizer in pure PyTorch.

Polylines (the projected samples of the 3D Bezier curves) are drawn as round-capped strokes of a
constant width into *ink* images (1 = black line, 0 = paper), in the pixel convention of
:mod:`pipeline.cameras`: pixel (row i, col j) covers ``[j, j+1] x [i, i+1]`` and is evaluated at its
centre ``p = (j + 0.5, i + 0.5)``; ``u`` (the first coordinate) is the column, ``v`` the row.

Semantics (shared exactly by :func:`rasterize_polylines` and :func:`rasterize_polylines_dense`):

* distance of a pixel centre to a curve: ``d_c(p) = min_k dist(p, segment_k)`` over the curve's
  segments (a zero-length segment is a point);
* coverage of a curve: ``c_c(p) = clamp(width/2 - d_c(p) + 0.5, 0, 1)``, i.e. the exact area of a
  1-pixel box filter across the stroke edge (a linear ramp of 1 px; ink 1 in the core, gradient
  -1 per pixel of distance inside the ramp, 0 outside it);
* curves composite by union: ``ink(p) = 1 - prod_c (1 - c_c(p))``; masked-out curves draw nothing.

Ink is non-zero only where ``d_c(p) < R = width/2 + 0.5`` (the stroke radius plus half a pixel of
filter), which is what the fast path exploits.
"""

from __future__ import annotations

import math

import torch
from torch.utils.checkpoint import checkpoint

__all__ = [
    "rasterize_polylines",
    "rasterize_polylines_dense",
    "stroke_width_px",
    "recommended_samples",
]

# Longest piece (in pixels along u or v) a segment is cut into for culling; the per-piece pixel
# window is then at most floor(_PIECE_PX + 2R) + 1 pixels on a side.
_PIECE_PX = 3.0
_EPS_LEN2 = 1e-12  # zero-length segments: t = 0 / eps = 0, i.e. the distance to the point
_EPS_D2 = 1e-12  # sqrt(max(d2, eps)) keeps the gradient finite at d = 0
_LOG_FULL = -20.0  # log(1 - c) stand-in for a fully covered pixel (see rasterize_polylines)


def stroke_width_px(res: int, width_at_512: float = 3.0) -> float:
    """Full stroke width in pixels for an image of side ``res``, scaled with resolution.

    The authors draw ~3 px wide lines at 512^2; the width scales linearly so that the drawing
    looks the same at every resolution (1.3125 px at 224^2).
    """
    if int(res) < 1:
        raise ValueError(f"res must be >= 1, got {res}")
    if not (math.isfinite(width_at_512) and width_at_512 > 0):
        raise ValueError(f"width_at_512 must be a positive number, got {width_at_512}")
    return float(width_at_512) * int(res) / 512.0


def recommended_samples(res: int) -> int:
    """Number of samples S per curve for projected curves in a ``res`` x ``res`` image.

    ``ceil(res / 10) + 1`` (24 at 224^2, 53 at 512^2): a curve as long as half the image side then
    has segments of ~5 px, whose chord error is below 0.1 px for radii of curvature >= 30 px.
    Keeping segments this short is the caller's job; the rasterizer draws exactly the polyline.
    """
    if int(res) < 1:
        raise ValueError(f"res must be >= 1, got {res}")
    return max(8, math.ceil(int(res) / 10) + 1)


# --------------------------------------------------------------------------------------------------
# Input checks and the shared per-pair math.
# --------------------------------------------------------------------------------------------------
def _check_inputs(points: torch.Tensor, res: int, width: float, curve_mask: torch.Tensor | None
                  ) -> tuple[torch.Tensor, int, float, torch.Tensor | None]:
    if not isinstance(points, torch.Tensor):
        raise TypeError(f"points must be a torch.Tensor, got {type(points).__name__}")
    if points.ndim != 4 or points.shape[-1] != 2:
        raise ValueError(f"points must be (V, C, S, 2), got {tuple(points.shape)}")
    if not points.is_floating_point():
        raise TypeError(f"points must be a floating tensor, got {points.dtype}")
    if points.shape[2] < 1:
        raise ValueError("points needs at least one sample per curve (S >= 1)")
    if not bool(torch.isfinite(points.detach()).all()):
        raise ValueError("points contains NaN or inf")
    if isinstance(res, bool) or int(res) != res or int(res) < 1:
        raise ValueError(f"res must be a positive integer, got {res}")
    width = float(width)
    if not (math.isfinite(width) and width > 0):
        raise ValueError(f"width must be a positive number of pixels, got {width}")
    C = points.shape[1]
    if curve_mask is not None:
        if not isinstance(curve_mask, torch.Tensor) or curve_mask.dtype != torch.bool:
            raise TypeError("curve_mask must be a bool tensor of shape (C,)")
        if curve_mask.shape != (C,):
            raise ValueError(f"curve_mask must have shape ({C},), got {tuple(curve_mask.shape)}")
        curve_mask = curve_mask.to(points.device)
    if points.shape[2] == 1:  # a single sample is a zero-length segment, i.e. a dot
        points = torch.cat([points, points], dim=2)
    return points, int(res), width, curve_mask


def _segment_dist(px: torch.Tensor, py: torch.Tensor, ax: torch.Tensor, ay: torch.Tensor,
                  bx: torch.Tensor, by: torch.Tensor) -> torch.Tensor:
    """Euclidean distance from points ``(px, py)`` to segments ``a -> b`` (all broadcastable)."""
    dx, dy = bx - ax, by - ay
    apx, apy = px - ax, py - ay
    len2 = (dx * dx + dy * dy).clamp_min(_EPS_LEN2)
    t = ((apx * dx + apy * dy) / len2).clamp(0.0, 1.0)
    ex, ey = apx - t * dx, apy - t * dy
    return (ex * ex + ey * ey).clamp_min(_EPS_D2).sqrt()


def _coverage(d: torch.Tensor, width: float) -> torch.Tensor:
    """1-px box-filter coverage of a stroke of full width ``width`` at distance ``d`` (pixels)."""
    return (0.5 * width + 0.5 - d).clamp(0.0, 1.0)


# --------------------------------------------------------------------------------------------------
# Dense reference.
# --------------------------------------------------------------------------------------------------
def _dense_chunk(pts: torch.Tensor, pix: torch.Tensor, width: float, keep: torch.Tensor | None
                 ) -> torch.Tensor:
    """Ink of P pixel centres ``pix`` (P, 2) for one view's curves ``pts`` (C, S, 2): all pairs."""
    a, b = pts[:, :-1], pts[:, 1:]  # (C, S-1, 2)
    px, py = pix[:, 0].view(-1, 1, 1), pix[:, 1].view(-1, 1, 1)
    d = _segment_dist(px, py, a[..., 0], a[..., 1], b[..., 0], b[..., 1])  # (P, C, S-1)
    cov = _coverage(d.amin(dim=2), width)  # (P, C)
    if keep is not None:
        cov = cov * keep.to(cov.dtype)
    return 1.0 - (1.0 - cov).prod(dim=1)


def rasterize_polylines_dense(points: torch.Tensor, res: int, width: float, *,
                              curve_mask: torch.Tensor | None = None,
                              chunk_pairs: int = 1 << 22) -> torch.Tensor:
    """Slow reference rasterizer: every pixel x segment pair is evaluated.

    Same contract and semantics as :func:`rasterize_polylines` (see the module docstring). The
    pixels are processed in chunks of about ``chunk_pairs`` pixel-segment pairs, each chunk under
    activation checkpointing, so memory stays bounded at 512^2 while every pair is still computed
    (twice when a backward pass is run).

    Args:
        points: (V, C, S, 2) pixel coordinates (u = column, v = row).
        res: image side H = W = res.
        width: full stroke width in pixels.
        curve_mask: optional (C,) bool, False = curve not drawn.

    Returns:
        (V, 1, res, res) ink in [0, 1], dtype of ``points``.
    """
    points, res, width, curve_mask = _check_inputs(points, res, width, curve_mask)
    V, C, S, _ = points.shape
    dev, dt = points.device, points.dtype
    centres = torch.arange(res, device=dev, dtype=dt) + 0.5
    pix = torch.stack(torch.meshgrid(centres, centres, indexing="xy"), dim=-1).reshape(-1, 2)  # (u, v)
    step = max(1, chunk_pairs // max(1, C * (S - 1)))
    views = []
    for v in range(V):
        chunks = []
        for s in range(0, pix.shape[0], step):
            if torch.is_grad_enabled() and points.requires_grad:
                chunks.append(checkpoint(_dense_chunk, points[v], pix[s:s + step], width, curve_mask,
                                         use_reentrant=False))
            else:
                chunks.append(_dense_chunk(points[v], pix[s:s + step], width, curve_mask))
        views.append(torch.cat(chunks).view(1, res, res))
    return torch.stack(views)


# --------------------------------------------------------------------------------------------------
# Fast path.
# --------------------------------------------------------------------------------------------------
@torch.no_grad()
def _cull(pts: torch.Tensor, res: int, R: float, curve_mask: torch.Tensor | None
          ) -> tuple[torch.Tensor, torch.Tensor]:
    """Find, without gradient, the (segment, pixel) pairs that decide the image.

    For each (view, curve, pixel) with ``d_c(p) < R`` returns the segment achieving the minimum.

    Args:
        pts: (V, C, S, 2) detached points.

    Returns:
        ``(seg, key)``: (M,) int64 flat segment index into the (V, C, S-1) segments and (M,) int64
        ``key = ((view * C + curve) * res + row) * res + col``, unique.
    """
    V, C, S, _ = pts.shape
    dev = pts.device
    n_seg = S - 1
    a = pts[:, :, :-1].reshape(-1, 2)
    b = pts[:, :, 1:].reshape(-1, 2)
    d = b - a
    # Clip each segment to the canvas grown by R + 1 (Liang-Barsky, in float64 so that far-away
    # projected points do not cost precision): pixels within R of a segment see it only there.
    a64, d64 = a.double(), d.double()
    lo, hi = -R - 1.0, res + R + 1.0
    zero = d64 == 0
    dsafe = torch.where(zero, torch.ones_like(d64), d64)
    ta, tb = (lo - a64) / dsafe, (hi - a64) / dsafe
    inside = (a64 >= lo) & (a64 <= hi)
    inf = torch.full_like(ta, math.inf)
    tin = torch.where(zero, torch.where(inside, -inf, inf), torch.minimum(ta, tb))
    tout = torch.where(zero, torch.where(inside, inf, -inf), torch.maximum(ta, tb))
    t0 = tin.amax(dim=1).clamp_min(0.0)
    t1 = tout.amin(dim=1).clamp_max(1.0)
    keep = t0 <= t1
    if curve_mask is not None:
        keep &= curve_mask.view(1, C, 1).expand(V, C, n_seg).reshape(-1)
    seg = keep.nonzero().squeeze(1)
    empty = torch.zeros(0, dtype=torch.int64, device=dev)
    if seg.numel() == 0:
        return empty, empty
    a64, d64, t0, t1 = a64[seg], d64[seg], t0[seg], t1[seg]
    # Cut the visible part into pieces no longer than _PIECE_PX along u and v.
    ext = d64.abs().amax(dim=1) * (t1 - t0)
    n_piece = torch.ceil(ext / (_PIECE_PX - 1e-3)).clamp_min(1).long()
    if bool((n_piece == 1).all()):
        pseg, s0, s1 = seg, t0, t1
    else:
        pseg = torch.repeat_interleave(seg, n_piece)
        rows = torch.repeat_interleave(torch.arange(seg.numel(), device=dev), n_piece)
        k = torch.arange(pseg.numel(), device=dev) - (torch.cumsum(n_piece, 0) - n_piece)[rows]
        span = (t1 - t0)[rows] / n_piece[rows]
        s0 = t0[rows] + span * k
        s1 = s0 + span
        a64, d64 = a64[rows], d64[rows]
    q0 = a64 + s0.unsqueeze(1) * d64
    q1 = a64 + s1.unsqueeze(1) * d64
    # Pixel centres j + 0.5 in [min - R, max + R]: j in [ceil(min - R - 0.5), floor(max + R - 0.5)].
    lo_px = torch.ceil(torch.minimum(q0, q1) - R - 0.5).long()
    hi_px = torch.floor(torch.maximum(q0, q1) + R - 0.5).long()
    K = int((hi_px - lo_px).max()) + 1
    K = max(1, min(K, res))
    # Slide windows into the canvas (they are never bigger than it): no per-pixel bounds mask.
    start = lo_px.clamp(0, res - K)  # (Np, 2) first (col, row) of each K x K window
    off = torch.arange(K, device=dev)
    # Distances (no grad) to the *original* segment of each piece, broadcast over the window:
    # (Np, 1, K) columns x (Np, K, 1) rows -> (Np, K, K), all contiguous elementwise kernels.
    dt = pts.dtype
    ax, ay = a[pseg, 0].view(-1, 1, 1), a[pseg, 1].view(-1, 1, 1)
    dx, dy = d[pseg, 0].view(-1, 1, 1), d[pseg, 1].view(-1, 1, 1)
    inv_len2 = 1.0 / (dx * dx + dy * dy).clamp_min(_EPS_LEN2)
    apx = (start[:, 0].to(dt).view(-1, 1, 1) + 0.5 - ax) + off.to(dt).view(1, 1, K)
    apy = (start[:, 1].to(dt).view(-1, 1, 1) + 0.5 - ay) + off.to(dt).view(1, K, 1)
    t = ((apx * dx + apy * dy) * inv_len2).clamp_(0.0, 1.0)
    ex = apx - t * dx
    ey = apy - t * dy
    d2 = ex * ex + ey * ey  # (Np, K, K)
    # Compact (view, curve, pixel) slots without sorting: every (view*C + curve, row) gets the
    # column span covered by its pieces' windows (a scatter over Np x K rows, not over pixels);
    # the spans laid end to end give each window pixel a slot in a buffer of ~(distinct pixels).
    Np = pseg.numel()
    vc = torch.div(pseg, n_seg, rounding_mode="floor")
    rows = ((vc * res + start[:, 1]).view(-1, 1) + off.view(1, K)).view(-1)  # (Np*K,)
    c0 = start[:, 0].view(-1, 1).expand(Np, K).reshape(-1)
    n_rows = V * C * res
    rmin = torch.full((n_rows,), res, dtype=torch.int64, device=dev).scatter_reduce_(0, rows, c0, "amin")
    rmax = torch.full((n_rows,), -1, dtype=torch.int64, device=dev).scatter_reduce_(0, rows, c0 + (K - 1), "amax")
    span = (rmax - rmin + 1).clamp_min_(0)
    n_slot = int(span.sum())
    rowbase = torch.cumsum(span, 0) - span - rmin  # slot of (row r, column x) = rowbase[r] + x
    slot = ((rowbase.index_select(0, rows) + c0).view(Np, K, 1) + off.view(1, 1, K)).view(-1)
    pair = torch.arange(Np * K * K, device=dev)
    d2 = d2.view(-1)
    if dt == torch.float32:
        # One scatter-min of (distance bits << 32 | pair): the IEEE bits of a float >= 0 order like
        # the float, the low word breaks ties; pairs with d >= R lose to (or are) the threshold.
        packed = (d2.view(torch.int32).to(torch.int64) << 32) | pair
        big = torch.iinfo(torch.int64).max
        buf = torch.full((n_slot,), big, dtype=torch.int64, device=dev).scatter_reduce_(0, slot, packed, "amin")
        thr = int(torch.tensor(R * R, dtype=torch.float32).view(torch.int32)) << 32
        best = buf[buf < thr] & 0xFFFFFFFF
    else:  # exact two-pass version (float64, e.g. for gradcheck)
        dmin = torch.full((n_slot,), math.inf, dtype=dt, device=dev).scatter_reduce_(0, slot, d2, "amin")
        cand = ((d2 < R * R) & (d2 == dmin.index_select(0, slot))).nonzero().squeeze(1)
        big = torch.iinfo(torch.int64).max
        buf = torch.full((n_slot,), big, dtype=torch.int64, device=dev)
        buf.scatter_reduce_(0, slot.index_select(0, cand), cand, "amin")
        best = buf[buf != big]
    if best.numel() == 0:
        return empty, empty
    kk = K * K
    piece = torch.div(best, kk, rounding_mode="floor")
    rem = best - piece * kk
    ii = torch.div(rem, K, rounding_mode="floor")
    st = start.index_select(0, piece)
    key = (vc.index_select(0, piece) * res + st[:, 1] + ii) * res + st[:, 0] + (rem - ii * K)
    return pseg.index_select(0, piece), key


def rasterize_polylines(points: torch.Tensor, res: int, width: float, *,
                        curve_mask: torch.Tensor | None = None) -> torch.Tensor:
    """Differentiable anti-aliased polyline strokes (fast, sparse evaluation).

    Args:
        points: (V, C, S, 2) pixel coordinates (u = column, v = row, see :mod:`pipeline.cameras`)
            of S samples along each of C curves in each of V views; consecutive samples form
            C * (S - 1) segments per view. Points may lie outside the canvas. Gradients flow to it.
        res: output side in pixels (H = W = res).
        width: full stroke width in pixels (see :func:`stroke_width_px`).
        curve_mask: optional (C,) bool, False = curve not drawn.

    Returns:
        (V, 1, res, res) ink in [0, 1] (1 = black line), dtype of ``points``; equal to
        :func:`rasterize_polylines_dense` up to float rounding (<= 1e-4).

    Why it is fast: a pixel farther than ``R = width/2 + 0.5`` from a curve gets no ink from it, so
    only pixel-segment pairs within R matter. Without gradient, each segment (clipped to the
    canvas, cut into pieces of <= 3 px) gets one fixed K x K pixel window (K ~ 2R + 4), built by
    broadcasting (no Python loop over views, curves or segments, no per-pixel index arithmetic);
    distances there are a handful of contiguous elementwise kernels; pairs with ``d < R`` are
    kept, and one integer sort of packed ``(view, curve, pixel, distance)`` keys picks for each
    (view, curve, pixel) the segment that is closest. Only those M winning pairs (a few per pixel
    of stroke) are recomputed with autograd, and the union ``1 - prod (1 - c)`` is a scatter-add
    of ``log(1 - c)`` into the image, so the autograd graph holds only O(M) and O(image) tensors.
    """
    points, res, width, curve_mask = _check_inputs(points, res, width, curve_mask)
    V, C, S, _ = points.shape
    R = 0.5 * width + 0.5
    seg, key = _cull(points.detach(), res, R, curve_mask)
    n_pix = V * res * res
    # Differentiable part, on the winning pairs only.
    n_seg = S - 1
    vc = torch.div(seg, n_seg, rounding_mode="floor")
    first = seg + vc  # index of the segment's first sample in points.view(-1, 2)
    flat = points.reshape(-1, 2)
    pa = flat.index_select(0, first)
    pb = flat.index_select(0, first + 1)
    col = key % res
    row = torch.div(key, res, rounding_mode="floor") % res
    pix = torch.div(key, res * res * C, rounding_mode="floor") * (res * res) + row * res + col
    dt = points.dtype
    d = _segment_dist(col.to(dt) + 0.5, row.to(dt) + 0.5, pa[:, 0], pa[:, 1], pb[:, 0], pb[:, 1])
    cov = _coverage(d, width)
    # Union: 1 - prod(1 - c) = 1 - exp(sum log1p(-c)), a scatter-add into the image. A curve with
    # c = 1 (where the clamp has zero gradient anyway) adds the constant _LOG_FULL: exp(-20) =
    # 2e-9, so the pixel is 1 (exactly, in float32) and the other curves there get ~0 gradient.
    # (-inf would be exact but sends torch.exp to a slow path, as do denormal results; 1 - exp is
    # used instead of -expm1, which is several times slower on CPU, for an error of ~1e-7.)
    full = (cov >= 1.0).detach()
    lg = torch.log1p(-cov.masked_fill(full, 0.0)).masked_fill(full, _LOG_FULL)
    acc = torch.zeros(n_pix, dtype=dt, device=points.device).index_add(0, pix, lg)
    return (1.0 - torch.exp(acc)).view(V, 1, res, res)
