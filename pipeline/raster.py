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
filter), which is what the fast path exploits. The two functions agree to float rounding (~1e-7 in
float32; the fast path writes fully covered pixels as 1 - 2e-9, exactly 1 in float32).

Inputs are float32 (fast, what the optimiser uses) or float64 (e.g. for gradcheck).
"""

from __future__ import annotations

import math
import sys

import torch
from torch.autograd.function import once_differentiable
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
_LITTLE_ENDIAN = sys.byteorder == "little"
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
    if points.dtype not in (torch.float32, torch.float64):
        raise TypeError(f"points must be float32 or float64, got {points.dtype}")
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
def _f32_bits(x: float) -> int:
    """IEEE-754 bits of float32(x) as an int (for x >= 0 they order like the floats)."""
    return int(torch.tensor(x, dtype=torch.float32).view(torch.int32))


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
def _cull(pts: torch.Tensor, res: int, R: float, r_full: float, curve_mask: torch.Tensor | None
          ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
    """Find, without gradient, the (segment, pixel) pairs that decide the image.

    For every (view, curve, pixel) with ``d_c(p) < R``: the segment of the curve closest to the
    pixel centre.

    Args:
        pts: (V, C, S, 2) detached points, S >= 2.
        res: image side.
        R: support radius of the coverage, ``width / 2 + 0.5`` px.
        r_full: radius of full coverage, ``width / 2 - 0.5`` px (none if <= 0).
        curve_mask: optional (C,) bool.

    Returns:
        ``(first, pix, uv, n_ramp)`` for the M winning pairs, the n_ramp pairs with
        ``r_full < d < R`` (coverage in the ramp) first, then those with ``d <= r_full``:
        first (M,) int64 index of the segment's first sample in ``pts.view(-1, 2)``, pix (M,)
        int64 flat index into the (V, res, res) image, uv (n_ramp, 2) pixel centres (dtype of
        ``pts``) of the ramp pairs.
    """
    V, C, S, _ = pts.shape
    dev, dt = pts.device, pts.dtype
    n_seg = S - 1
    a = pts[:, :, :-1].reshape(-1, 2)
    d = (pts[:, :, 1:] - pts[:, :, :-1]).reshape(-1, 2)
    empty_i = torch.zeros(0, dtype=torch.int64, device=dev)
    empty = (empty_i, empty_i, torch.zeros(0, 2, dtype=dt, device=dev), 0)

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

    # 4. Squared distances (no grad) from the window pixels to the piece's *original* segment.
    #    Layout (row ii, col jj, piece): every big op is a broadcast of (K, 1, Np) and (1, K, Np)
    #    operands whose innermost, vectorised loop runs over the Np pieces (not over K ~ 7).
    sa = a.index_select(0, pseg)
    sd = d.index_select(0, pseg)
    u = sd / (sd * sd).sum(1, keepdim=True).clamp_min_(_EPS_LEN2)  # (Np, 2): d / |d|^2
    ap = (start.to(dt) + 0.5 - sa).t()  # (2, Np): window corner pixel centre minus segment start
    offf = off.to(dt).view(K, 1)
    apx = (ap[0] + offf).unsqueeze(0)  # (1, K, Np), by column jj
    apy = (ap[1] + offf).unsqueeze(1)  # (K, 1, Np), by row ii
    t = (apy * u[:, 1]).add(apx * u[:, 0]).clamp_(0.0, 1.0)  # (K, K, Np) closest-point parameter
    ex = apx - t * sd[:, 0]
    ey = apy - t * sd[:, 1]
    d2 = ex.mul_(ex).add_(ey.mul_(ey)).view(-1)

    # 5. Slots for (view, curve, pixel) without sorting: each (view * C + curve, row) gets the
    #    column span of the windows touching it (a scatter over K x Np window rows, not pixels);
    #    spans laid end to end number the slots, about one per distinct pixel near the curve.
    #    Rows are numbered within each curve's own row range, so the tables stay small.
    vc = torch.div(pseg, n_seg, rounding_mode="floor")
    y0 = start[:, 1]
    n_vc = V * C
    vc_lo = torch.full((n_vc,), res, dtype=torch.int64, device=dev).scatter_reduce_(0, vc, y0, "amin")
    vc_hi = torch.full((n_vc,), -1, dtype=torch.int64, device=dev).scatter_reduce_(0, vc, y0, "amax")
    n_r = (vc_hi - vc_lo).add_(K).clamp_min_(0)
    vc_row0 = torch.cumsum(n_r, 0).sub_(n_r).sub_(vc_lo)  # row id of (vc, y) = vc_row0[vc] + y
    n_rows = int(n_r.sum())
    rows = (vc_row0.index_select(0, vc) + y0) + off.view(K, 1)  # (K, Np)
    c0 = start[:, 0].expand(K, Np)
    rmin = torch.full((n_rows,), res, dtype=torch.int64, device=dev).scatter_reduce_(0, rows.reshape(-1), c0.reshape(-1), "amin")
    rmax = torch.full((n_rows,), -1, dtype=torch.int64, device=dev).scatter_reduce_(0, rows.reshape(-1), c0.reshape(-1), "amax")
    span = (rmax - rmin).add_(K).clamp_min_(0)
    n_slot = int(span.sum())
    rowbase = torch.cumsum(span, 0).sub_(span).sub_(rmin)  # slot of (row r, column x) = rowbase[r] + x
    rb = rowbase.index_select(0, rows.view(-1)).view(K, Np) + c0
    slot = (rb.unsqueeze(1) + off.view(1, K, 1)).view(-1)  # (K * K * Np,)

    # 6. Closest segment per slot, among pairs with d < R. A pair is coded in 32 bits as
    #    (ii * K + jj) << pb | piece.
    pb = max(1, (Np - 1).bit_length())
    if ((K * K) << pb) >= (1 << 31):  # pragma: no cover - millions of pieces
        raise ValueError("too many segments for one rasterizer call; split the views")
    code = ((torch.arange(K * K, dtype=torch.int32, device=dev) << pb).view(K, K, 1)
            + torch.arange(Np, dtype=torch.int32, device=dev)).view(-1)
    big = torch.iinfo(torch.int64).max
    if dt == torch.float32:
        # One scatter-min over int64 words (high: IEEE bits of d2, which order like the float for
        # d2 >= 0; low: the pair code, the tie-break), made by viewing an (N, 2) int32 stack.
        words = [code, d2.view(torch.int32)] if _LITTLE_ENDIAN else [d2.view(torch.int32), code]
        packed = torch.stack(words, dim=1).view(torch.int64).view(-1)
        buf = torch.full((n_slot,), big, dtype=torch.int64, device=dev).scatter_reduce_(0, slot, packed, "amin")
        # Classify the slots by thresholds on the packed words.
        thr = _f32_bits(R * R) << 32
        ramp_m = buf < thr
        if r_full > 0:
            full_m = buf < ((_f32_bits(r_full * r_full) + 1) << 32)
            ramp_m &= ~full_m
        else:
            full_m = torch.zeros_like(ramp_m)
        # Branch-free compaction (nonzero is slow on CPU): ramp slots first, then full ones, at
        # positions 1.. of the output; position 0 collects everything else.
        pos_r = torch.cumsum(ramp_m, 0)
        pos_f = torch.cumsum(full_m, 0)
        n_ramp, n_full = int(pos_r[-1]), int(pos_f[-1])
        dest = pos_r.mul_(ramp_m).add_(pos_f.add_(n_ramp).mul_(full_m))
        best = torch.empty(n_ramp + n_full + 1, dtype=torch.int64, device=dev).scatter_(0, dest, buf)[1:]
        win = (best & 0xFFFFFFFF).to(torch.int32)
    else:  # exact two-pass version (float64, e.g. for gradcheck)
        dmin = torch.full((n_slot,), math.inf, dtype=dt, device=dev).scatter_reduce_(0, slot, d2, "amin")
        cand = ((d2 < R * R) & (d2 == dmin.index_select(0, slot))).nonzero().squeeze(1)
        buf = torch.full((n_slot,), big, dtype=torch.int64, device=dev)
        buf.scatter_reduce_(0, slot.index_select(0, cand), cand, "amin")
        best = buf[buf != big]
        full = d2.index_select(0, best) <= (r_full * r_full if r_full > 0 else -1.0)
        n_ramp = int((~full).sum())
        win = code.index_select(0, torch.cat([best[~full], best[full]]))
    if win.numel() == 0:
        return empty

    # 7. Decode the winning pairs with masks, shifts and K*K-entry tables (no integer division).
    piece = (win & ((1 << pb) - 1)).long()
    q = (win >> pb).long()
    view0 = torch.div(vc, C, rounding_mode="floor") * (res * res)
    pix_base = view0.add_(start[:, 1] * res).add_(start[:, 0])  # (Np,) image index of the corner
    tab_pix = (off.view(K, 1) * res + off.view(1, K)).view(-1)  # (K*K,) offset ii * res + jj
    pix = pix_base.index_select(0, piece).add_(tab_pix.index_select(0, q))
    pr, qr = piece[:n_ramp], q[:n_ramp]
    tab_uv = torch.stack([off.repeat(K), off.repeat_interleave(K)], dim=1).to(dt).add_(0.5)  # (jj, ii)
    uv = start.index_select(0, pr).to(dt).add_(tab_uv.index_select(0, qr))
    first = pseg + vc  # (Np,) index of the segment's first sample in pts.view(-1, 2)
    return first.index_select(0, piece), pix, uv, n_ramp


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
    segment. Only these M winning pairs (a few per pixel of stroke) are recomputed differentiably,
    and only those in the 1-px ramp of the filter carry gradient (the core has c = 1): the union
    ``1 - prod (1 - c)`` is a scatter-add of ``log(1 - c)`` into the image, and one autograd
    Function with a hand-written sparse backward (:class:`_StrokeInk`) saves O(M) tensors and
    makes no image-sized temporaries on the way back. No sort, no per-pixel Python work.
    """
    points, res, width, curve_mask = _check_inputs(points, res, width, curve_mask)
    V, C, S, _ = points.shape
    hw = 0.5 * width
    R = hw + 0.5
    first, pix, uv, n_ramp = _cull(points.detach(), res, R, hw - 0.5, curve_mask)
    # Fully covered pairs (c = 1, d <= w/2 - 0.5) are constants: log(1 - c) -> _LOG_FULL. exp(-20)
    # = 2e-9, so such a pixel is 1 (exactly, in float32) and the other curves there get ~0
    # gradient; -inf would be exact but sends torch.exp to a slow path, as do denormal results.
    pix_full = pix[n_ramp:]
    first, pix = first[:n_ramp], pix[:n_ramp]
    ink = _StrokeInk.apply(points.reshape(-1, 2), first, uv, pix, pix_full, V * res * res, hw)
    return ink.view(V, 1, res, res)


class _StrokeInk(torch.autograd.Function):
    """Distances, coverage and union of the winning pairs, with a hand-written sparse backward.

    forward(flat (P, 2) points, first (M,) segment start index into ``flat``, uv (M, 2) pixel
    centres, pix (M,) image index, pix_full (F,) image index of fully covered pairs, n_pix, hw)
    -> (n_pix,) ink. For the M ramp pairs (``w/2 - 0.5 < d < w/2 + 0.5``):

        t = clamp((uv - a).(b - a) / |b - a|^2, 0, 1),  e = uv - a - t (b - a),  d = |e|
        x = 1 - c = d - (w/2 - 0.5),  acc[pix] += log(x),  acc[pix_full] += _LOG_FULL,
        ink = 1 - exp(acc).

    Backward, with E = exp(acc) at the pair's pixel (so E / x = prod over the *other* curves of
    (1 - c), finite even as x -> 0): d ink / d e = -(E / x) e / d, and since t is the optimum
    (d dist / d t = 0, or t clamped), d e / d a = -(1 - t), d e / d b = -t. Only O(M) work and
    two index_adds into the (P, 2) point gradient: no image-sized temporaries, no autograd graph.
    ``rasterize_polylines_dense`` (plain autograd) and gradcheck in the tests check it.
    """

    @staticmethod
    def forward(ctx, flat, first, uv, pix, pix_full, n_pix, hw):
        dt, dev = flat.dtype, flat.device
        pa = flat.index_select(0, first)
        sd = flat.index_select(0, first + 1).sub_(pa)  # b - a
        ap = uv - pa  # exact for nearby points (Sterbenz), unlike uv - lerp(a, b, t)
        t = (ap * sd).sum(1).div_((sd * sd).sum(1).clamp_min_(_EPS_LEN2)).clamp_(0.0, 1.0).unsqueeze(1)
        e = ap.sub_(sd.mul_(t))
        d = (e * e).sum(1).clamp_min_(_EPS_D2).sqrt_()
        # 1 - c = d - w/2 + 0.5 in (0, 1) for ramp pairs; the clamp guards rounding at c -> 1.
        x = (d - (hw - 0.5)).clamp_min_(1e-30)
        acc = torch.zeros(n_pix, dtype=dt, device=dev)
        acc.index_add_(0, pix_full, torch.full((pix_full.numel(),), _LOG_FULL, dtype=dt, device=dev))
        acc.index_add_(0, pix, torch.log(x))
        ink = acc.exp_()  # exp(acc) = prod (1 - c) = 1 - ink
        w = ink.index_select(0, pix).div_(x).div_(d)  # E / (x d)
        ink.neg_().add_(1.0)
        ctx.save_for_backward(first, pix, t, e, w)
        ctx.n_points = flat.shape[0]
        return ink

    @staticmethod
    @once_differentiable
    def backward(ctx, grad):
        first, pix, t, e, w = ctx.saved_tensors
        # h = d loss / d a_eff = -(d loss / d e); d loss / d b = t h, d loss / d a = (1 - t) h.
        h = e * grad.index_select(0, pix).mul_(w).unsqueeze(1)  # dL/de = -h
        gb = h * t
        ga = h.sub_(gb)
        g = torch.zeros(ctx.n_points, 2, dtype=e.dtype, device=e.device)
        g.index_add_(0, first, ga).index_add_(0, first + 1, gb)
        return g, None, None, None, None, None, None
