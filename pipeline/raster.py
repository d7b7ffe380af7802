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
def _clip_params(a: torch.Tensor, d: torch.Tensor, lo: float, hi: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Liang-Barsky: parameters ``[t0, t1]`` of the part of segments ``a + t d`` (N, 2), t in
    [0, 1], inside the box ``[lo, hi]^2``; ``t0 > t1`` where the segment misses the box."""
    zero = d == 0
    dsafe = torch.where(zero, torch.ones_like(d), d)
    ta, tb = (lo - a) / dsafe, (hi - a) / dsafe
    outside = (a < lo) | (a > hi)
    big = torch.where(outside, -math.inf, math.inf)  # axis-parallel: all or nothing
    tin = torch.where(zero, -big, torch.minimum(ta, tb)).amax(dim=1).clamp_min(0.0)
    tout = torch.where(zero, big, torch.maximum(ta, tb)).amin(dim=1).clamp_max(1.0)
    return tin, tout


@torch.no_grad()
def _cull(pts: torch.Tensor, res: int, R: float, curve_mask: torch.Tensor | None
          ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Find, without gradient, the (segment, pixel) pairs that decide the image.

    For every (view, curve, pixel) with ``d_c(p) < R``: the segment of the curve closest to the
    pixel centre.

    Args:
        pts: (V, C, S, 2) detached points, S >= 2.
        res: image side.
        R: support radius of the coverage, ``width / 2 + 0.5`` px.
        curve_mask: optional (C,) bool.

    Returns:
        ``(seg, pix, uv, d2)`` for the M winning pairs: seg (M,) int64 flat index into the
        (V, C, S-1) segments, pix (M,) int64 flat index into the (V, res, res) image, uv (M, 2)
        pixel centre (float, dtype of ``pts``), d2 (M,) squared distance.
    """
    V, C, S, _ = pts.shape
    dev, dt = pts.device, pts.dtype
    n_seg = S - 1
    a = pts[:, :, :-1].reshape(-1, 2)
    d = (pts[:, :, 1:] - pts[:, :, :-1]).reshape(-1, 2)
    empty_i = torch.zeros(0, dtype=torch.int64, device=dev)
    empty = (empty_i, empty_i, torch.zeros(0, 2, dtype=dt, device=dev), torch.zeros(0, dtype=dt, device=dev))

    # 1. Segments: drop masked ones, clip the rest to the canvas grown by R + 1 (float64, so that
    #    far-away projected points cost no precision): within R of a pixel they lie there.
    a64, d64 = a.double(), d.double()
    t0, t1 = _clip_params(a64, d64, -R - 1.0, res + R + 1.0)
    keep = t0 <= t1
    if curve_mask is not None:
        keep &= curve_mask.view(1, C, 1).expand(V, C, n_seg).reshape(-1)
    seg = keep.nonzero().squeeze(1)
    if seg.numel() == 0:
        return empty
    a64, d64, t0, t1 = a64.index_select(0, seg), d64.index_select(0, seg), t0[seg], t1[seg]

    # 2. Pieces of at most _PIECE_PX along u and v (a typical segment is one piece).
    ext = d64.abs().amax(dim=1) * (t1 - t0)
    n_piece = torch.ceil(ext * (1.0 / (_PIECE_PX - 1e-3))).clamp_min_(1).long()
    if int(n_piece.max()) == 1:
        pseg, s0, s1 = seg, t0, t1
    else:
        owner = torch.repeat_interleave(torch.arange(seg.numel(), device=dev), n_piece)
        k = torch.arange(owner.numel(), device=dev) - (torch.cumsum(n_piece, 0) - n_piece)[owner]
        span = ((t1 - t0) / n_piece)[owner]
        s0 = t0[owner] + span * k
        s1 = s0 + span
        pseg, a64, d64 = seg[owner], a64[owner], d64[owner]
    q0 = a64 + s0.unsqueeze(1) * d64
    q1 = a64 + s1.unsqueeze(1) * d64

    # 3. One K x K pixel window per piece: pixel centres j + 0.5 in [min - R, max + R], i.e.
    #    j in [ceil(min - R - 0.5), floor(max + R - 0.5)]; K is the largest such range.
    lo_px = torch.ceil(torch.minimum(q0, q1) - (R + 0.5)).long()
    hi_px = torch.floor(torch.maximum(q0, q1) + (R - 0.5)).long()
    K = max(1, min(int((hi_px - lo_px).max()) + 1, res))
    # Windows slid into the canvas (K <= res) need no per-pixel bounds mask.
    start = lo_px.clamp_(0, res - K)  # (Np, 2): first (col, row)
    Np = pseg.numel()
    off = torch.arange(K, device=dev)
    offf = off.to(dt)

    # 4. Squared distances (no grad) to the piece's *original* segment on the (Np, K, K) grid:
    #    (Np, 1, K) columns x (Np, K, 1) rows, so every big op is one contiguous broadcast kernel.
    sa = a.index_select(0, pseg)
    sd = d.index_select(0, pseg)
    ap = start.to(dt) + 0.5 - sa  # (Np, 2): window corner pixel centre minus segment start
    apx = ap[:, 0:1].unsqueeze(1) + offf.view(1, 1, K)  # (Np, 1, K)
    apy = ap[:, 1:2].unsqueeze(2) + offf.view(1, K, 1)  # (Np, K, 1)
    dx, dy = sd[:, 0].view(-1, 1, 1), sd[:, 1].view(-1, 1, 1)
    inv_len2 = 1.0 / (dx * dx + dy * dy).clamp_min_(_EPS_LEN2)
    t = (apx * (dx * inv_len2) + apy * (dy * inv_len2)).clamp_(0.0, 1.0)
    ex = apx - t * dx
    ey = apy - t * dy
    d2 = (ex * ex).add_(ey * ey).view(-1)  # (Np*K*K,)

    # 5. Slots for (view, curve, pixel) without sorting: each (view * C + curve, row) gets the
    #    column span of the windows touching it (a scatter over Np*K window rows, not pixels);
    #    spans laid end to end number the slots, about one per distinct pixel near the curve.
    vc = torch.div(pseg, n_seg, rounding_mode="floor")
    rows = ((vc * res + start[:, 1]).view(-1, 1) + off.view(1, K)).view(-1)  # (Np*K,)
    c0 = start[:, 0].view(-1, 1).expand(Np, K).reshape(-1)
    n_rows = V * C * res
    rmin = torch.full((n_rows,), res, dtype=torch.int64, device=dev).scatter_reduce_(0, rows, c0, "amin")
    rmax = torch.full((n_rows,), -1, dtype=torch.int64, device=dev).scatter_reduce_(0, rows, c0, "amax")
    span = (rmax - rmin).add_(K).clamp_min_(0)
    n_slot = int(span.sum())
    rowbase = torch.cumsum(span, 0).sub_(span).sub_(rmin)  # slot of (row r, column x) = rowbase[r] + x
    slot = ((rowbase.index_select(0, rows) + c0).view(Np, K, 1) + off.view(1, 1, K)).view(-1)

    # 6. Closest segment per slot, among pairs with d < R.
    big = torch.iinfo(torch.int64).max
    if dt == torch.float32:
        # One scatter-min over int64 words (high: IEEE bits of d2 >= 0, which order like the float;
        # low: pair index, the tie-break), assembled by viewing an int32 (N, 2) stack as int64.
        pair = torch.arange(Np * K * K, dtype=torch.int32, device=dev)
        packed = torch.stack([pair, d2.view(torch.int32)], dim=1).view(torch.int64).view(-1)
        if not torch.tensor([1], dtype=torch.int32).view(torch.int16)[0] == 1:  # pragma: no cover
            packed = torch.stack([d2.view(torch.int32), pair], dim=1).view(torch.int64).view(-1)
        buf = torch.full((n_slot,), big, dtype=torch.int64, device=dev).scatter_reduce_(0, slot, packed, "amin")
        thr = int(torch.tensor(R * R, dtype=torch.float32).view(torch.int32)) << 32
        best = buf[buf < thr]
        win = best & 0xFFFFFFFF
        wd2 = (best >> 32).to(torch.int32).view(torch.float32)
    else:  # exact two-pass version (float64, e.g. for gradcheck)
        dmin = torch.full((n_slot,), math.inf, dtype=dt, device=dev).scatter_reduce_(0, slot, d2, "amin")
        cand = ((d2 < R * R) & (d2 == dmin.index_select(0, slot))).nonzero().squeeze(1)
        buf = torch.full((n_slot,), big, dtype=torch.int64, device=dev)
        buf.scatter_reduce_(0, slot.index_select(0, cand), cand, "amin")
        win = buf[buf != big]
        wd2 = d2.index_select(0, win)
    if win.numel() == 0:
        return empty

    # 7. Decode the winning pairs.
    kk = K * K
    piece = torch.div(win, kk, rounding_mode="floor")
    rem = win - piece * kk
    ii = torch.div(rem, K, rounding_mode="floor")
    colrow = start.index_select(0, piece) + torch.stack([rem - ii * K, ii], dim=1)  # (M, 2)
    view = torch.div(vc.index_select(0, piece), C, rounding_mode="floor")
    pix = (view * res + colrow[:, 1]) * res + colrow[:, 0]
    return pseg.index_select(0, piece), pix, colrow.to(dt) + 0.5, wd2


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
    canvas, cut into pieces of <= 3 px) gets one fixed K x K pixel window (K ~ 2R + 4) built by
    broadcasting: no Python loop over views, curves or segments, and the distances are a dozen
    contiguous elementwise kernels. A scatter-min of packed (distance, pair) integers into compact
    per-(view, curve, pixel) slots (no sort) keeps, for each (view, curve, pixel), the closest
    segment. Only these M winning pairs (a few per pixel of stroke) are recomputed with autograd,
    and only those in the 1-px ramp of the filter carry gradient; the union ``1 - prod (1 - c)`` is
    a scatter-add of ``log(1 - c)`` into the image. The graph holds a handful of O(M) tensors.
    """
    points, res, width, curve_mask = _check_inputs(points, res, width, curve_mask)
    V, C, S, _ = points.shape
    dt, dev = points.dtype, points.device
    hw = 0.5 * width
    R = hw + 0.5
    seg, pix, uv, d2 = _cull(points.detach(), res, R, curve_mask)
    first = seg + torch.div(seg, S - 1, rounding_mode="floor")  # first sample in points.view(-1, 2)
    # Fully covered pairs (c = 1, d <= w/2 - 0.5) are constants: log(1 - c) -> _LOG_FULL. exp(-20)
    # = 2e-9, so such a pixel is 1 (exactly, in float32) and the other curves there get ~0
    # gradient; -inf would be exact but sends torch.exp to a slow path, as do denormal results.
    acc = torch.zeros(V * res * res, dtype=dt, device=dev)
    if hw > 0.5:
        full = d2 <= (hw - 0.5) ** 2
        acc.index_fill_(0, pix[full], 0.0)  # no-op that keeps shapes honest for empty masks
        acc.index_add_(0, pix[full], torch.full_like(d2[full], _LOG_FULL))
        ramp = (~full).nonzero().squeeze(1)
        seg_first, pix, uv = first.index_select(0, ramp), pix.index_select(0, ramp), uv.index_select(0, ramp)
    else:
        seg_first = first
    # Differentiable part, on the ramp pairs only. The closest-point parameter t is taken without
    # gradient: d(dist)/dt = 0 at the optimum (and t is constant where clamped), so the gradient
    # is the same and the graph is smaller.
    flat = points.reshape(-1, 2)
    pa = flat.index_select(0, seg_first)
    pb = flat.index_select(0, seg_first + 1)
    with torch.no_grad():
        sd = pb - pa
        t = ((uv - pa) * sd).sum(1).div_((sd * sd).sum(1).clamp_min_(_EPS_LEN2)).clamp_(0.0, 1.0).unsqueeze(1)
    e = uv - torch.lerp(pa, pb, t)
    dist2 = (e * e).sum(1)
    if hw < 0.5:  # d = 0 can be inside the ramp: keep sqrt's gradient finite
        dist2 = dist2.clamp_min(_EPS_D2)
    # c = w/2 + 0.5 - d in (0, 1) here, so log(1 - c) = log(d - w/2 + 0.5).
    lg = torch.log(dist2.sqrt() - (hw - 0.5))
    acc = acc.index_add(0, pix, lg)
    # 1 - exp (not -expm1, several times slower on CPU): absolute error ~1e-7 where ink is tiny.
    return (1.0 - torch.exp(acc)).view(V, 1, res, res)
