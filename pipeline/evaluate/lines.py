"""Line agreement and tangle metrics, exactly as defined in ``shared/notes/metrics.md`` (binding).

* :func:`line_precision_recall` / :func:`line_scores` - "Line precision, recall and F": per view,
  precision@tau = share of curve ink pixels within ``tau`` px (Euclidean, distance transforms) of a
  target ink pixel, recall@tau the converse; mean P and mean R over views, F = 2PR / (P + R) of
  those means. Keys ``line_precision``, ``line_recall``, ``line_f`` (tau = 4 px) and ``*_2px``.
* :func:`tangle_stats` - "Tangle statistics": ``loop_rate``, ``turning``, ``crossings`` of the
  curves' projected polylines.
* :func:`hidden_samples` / :func:`render_visible_curves` - the ``line_*_visible`` variant: curve
  samples hidden by the surface (the ray from the camera centre hits the mesh more than 0.01
  before the sample) are not drawn.

Images are *ink* maps (1 = black line). Pixel coordinates follow :mod:`pipeline.geometry.cameras`
(u = column, v = row down). Only numpy is imported at module level; scipy, open3d, torch and the
project's raster / camera modules are imported where they are used.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

__all__ = ["MAIN_TOL_PX", "line_precision_recall", "line_precision_recall_at", "line_scores", "tangle_stats", "polyline_turning", "polyline_loops",
           "hidden_samples", "render_visible_curves", "HIDDEN_MARGIN"]

HIDDEN_MARGIN = 0.01  # metrics.md: hidden when the ray hits the mesh more than 0.01 before the sample


def _as_np(x: Any) -> np.ndarray:
    if hasattr(x, "detach"):  # torch tensor, without importing torch here
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _as_2d(x: Any, what: str) -> np.ndarray:
    a = _as_np(x)
    while a.ndim > 2 and a.shape[0] == 1:  # (1, H, W) or (1, 1, H, W)
        a = a[0]
    if a.ndim != 2:
        raise ValueError(f"{what} must be (H, W) (or with leading 1-axes), got {a.shape}")
    return a


# ----------------------------------------------------------------------------------------------
# Line precision / recall / F
# ----------------------------------------------------------------------------------------------

def line_precision_recall(curve_mask: np.ndarray, target_mask: np.ndarray, tau: float
                          ) -> tuple[float, float]:
    """Precision and recall at tolerance ``tau`` between two pixel sets of one view.

    Args:
        curve_mask: (H, W) bool, ink pixels A of the curve render.
        target_mask: (H, W) bool, ink pixels B of the target (Freestyle) render.
        tau: tolerance in pixels; a pixel counts when its Euclidean distance (pixel centre to
            pixel centre) to the other set is ``<= tau``.

    Returns:
        ``(precision, recall)``: share of A within ``tau`` of B, share of B within ``tau`` of A.
        Both empty -> (1.0, 1.0); exactly one empty -> (0.0, 0.0).
    """
    return line_precision_recall_at(curve_mask, target_mask, (tau,))[0]


def line_precision_recall_at(curve_mask: np.ndarray, target_mask: np.ndarray, taus: Sequence[float]
                             ) -> list[tuple[float, float]]:
    """:func:`line_precision_recall` at each of ``taus``, from one pair of distance transforms."""
    from scipy.ndimage import distance_transform_edt

    a = _as_2d(curve_mask, "curve_mask").astype(bool)
    b = _as_2d(target_mask, "target_mask").astype(bool)
    if a.shape != b.shape:
        raise ValueError(f"masks differ in shape: {a.shape} vs {b.shape}")
    taus = [float(t) for t in taus]
    for tau in taus:
        if not (np.isfinite(tau) and tau >= 0):
            raise ValueError(f"tau must be a finite number >= 0, got {tau}")
    na, nb = int(a.sum()), int(b.sum())
    if na == 0 and nb == 0:
        return [(1.0, 1.0)] * len(taus)
    if na == 0 or nb == 0:
        return [(0.0, 0.0)] * len(taus)
    d_to_b = distance_transform_edt(~b)[a]  # distance of every A pixel to the nearest B pixel
    d_to_a = distance_transform_edt(~a)[b]
    return [(float(np.count_nonzero(d_to_b <= tau)) / na, float(np.count_nonzero(d_to_a <= tau)) / nb)
            for tau in taus]


def _f_score(p: float, r: float) -> float:
    return 0.0 if p + r <= 0 else 2.0 * p * r / (p + r)


#: the main tolerance of the line metrics, in pixels at 512² (metrics.md): its keys carry no tag
MAIN_TOL_PX = 4.0


def _tau_tag(tau: float) -> str:
    """Key tag of a tolerance: :data:`MAIN_TOL_PX` is the main one (no tag), others ``_{tau}px`` (``_2px``)."""
    return "" if float(tau) == MAIN_TOL_PX else f"_{float(tau):g}px"


def line_scores(curve_inks: Sequence[Any], target_inks: Sequence[Any],
                taus: Sequence[float] = (MAIN_TOL_PX, 2.0), threshold: float = 0.5,
                suffix: str = "") -> dict[str, float]:
    """Line precision, recall and F over views (metrics.md).

    Args:
        curve_inks: V ink maps (H, W) float in [0, 1] (1 = line; leading 1-axes allowed, numpy or
            torch) of the curve renders.
        target_inks: V ink maps of the target renders of the same views, same shape.
        taus: tolerances in pixels; 4 gives ``line_precision`` / ``line_recall`` / ``line_f``,
            any other tau ``line_precision_{tau}px`` etc. (2 -> ``line_precision_2px``).
        threshold: ink pixels are ``ink > threshold``.
        suffix: appended to every key (``"_visible"`` -> ``line_precision_visible``,
            ``line_precision_2px_visible``).

    Returns:
        ``{line_precision, line_recall, line_f}`` (+ tag, + suffix) per tau: mean precision and
        mean recall over the views, and F = 2PR / (P + R) of those means (0 when P + R = 0).
    """
    curve_inks, target_inks = list(curve_inks), list(target_inks)
    if len(curve_inks) != len(target_inks):
        raise ValueError(f"{len(curve_inks)} curve renders vs {len(target_inks)} target renders")
    if not curve_inks:
        raise ValueError("need at least one view")
    tags = [_tau_tag(t) for t in taus]
    if len(set(tags)) != len(tags):
        raise ValueError(f"taus must be distinct, got {tuple(taus)}")
    masks = [(_as_2d(c, "curve ink") > threshold, _as_2d(t, "target ink") > threshold)
             for c, t in zip(curve_inks, target_inks)]
    out: dict[str, float] = {}
    per_view = np.array([line_precision_recall_at(a, b, taus) for a, b in masks], dtype=np.float64)  # (V, T, 2)
    for k, (tau, tag) in enumerate(zip(taus, tags)):
        pr = per_view[:, k]
        p, r = float(pr[:, 0].mean()), float(pr[:, 1].mean())
        out[f"line_precision{tag}{suffix}"] = p
        out[f"line_recall{tag}{suffix}"] = r
        out[f"line_f{tag}{suffix}"] = _f_score(p, r)
    return out


# ----------------------------------------------------------------------------------------------
# Tangle statistics
# ----------------------------------------------------------------------------------------------

_REL_EPS = 1e-9  # segments shorter than this times the coordinate scale are treated as zero-length
_LOOP_TURN_MARGIN = 1e-6  # radians: polyline_loops pairs the segments of polylines turning by more than pi less this


def _candidate_pairs(lo: np.ndarray, hi: np.ndarray, group: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i, j), i != j, of boxes whose closed bounding boxes overlap, within a group.

    Sort-and-sweep on x: with boxes sorted by (group, xmin), box i finds the later boxes j whose
    xmin lies in [xmin_i, xmax_i] (every x-overlapping pair exactly once), then y is checked.

    Args:
        lo, hi: (K, 2) box corners. group: (K,) int, boxes of different groups never pair.
    """
    K = lo.shape[0]
    if K < 2:
        e = np.zeros(0, dtype=np.int64)
        return e, e
    span = float(max(hi[:, 0].max() - lo[:, 0].min(), 0.0)) + 1.0
    base = lo[:, 0].min()
    key_lo = (lo[:, 0] - base) + group * (2.0 * span)  # groups laid out far apart on x
    key_hi = (hi[:, 0] - base) + group * (2.0 * span)
    order = np.argsort(key_lo, kind="stable")
    s_lo, s_hi = key_lo[order], key_hi[order]
    end = np.searchsorted(s_lo, s_hi, side="right")
    start = np.arange(1, K + 1)
    counts = np.maximum(end - start, 0)
    total = int(counts.sum())
    if total == 0:
        e = np.zeros(0, dtype=np.int64)
        return e, e
    ii = np.repeat(np.arange(K), counts)
    first = np.cumsum(counts) - counts
    jj = ii + 1 + (np.arange(total) - np.repeat(first, counts))
    i, j = order[ii], order[jj]
    keep = (lo[i, 1] <= hi[j, 1]) & (lo[j, 1] <= hi[i, 1])
    return i[keep], j[keep]


def _proper_intersections(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray,
                          tol: np.ndarray | float) -> np.ndarray:
    """(K,) bool: segment a-b properly crosses c-d (interiors cross at one point; touching,
    endpoint contact and collinear overlap do not count). Points are (K, 2); ``tol`` is the
    orientation magnitude treated as zero."""
    def orient(p, q, r):
        return (q[:, 0] - p[:, 0]) * (r[:, 1] - p[:, 1]) - (q[:, 1] - p[:, 1]) * (r[:, 0] - p[:, 0])

    def sgn(x):
        return np.where(x > tol, 1, np.where(x < -tol, -1, 0))

    o1, o2 = sgn(orient(a, b, c)), sgn(orient(a, b, d))
    o3, o4 = sgn(orient(c, d, a)), sgn(orient(c, d, b))
    return (o1 * o2 < 0) & (o3 * o4 < 0)


def _segments(p: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Segments (V*N, S-1, 2) of polylines (V, N, S, 2) and which are not degenerate (V*N, S-1)."""
    V, N, S, _ = p.shape
    seg = np.diff(p, axis=2).reshape(V * N, S - 1, 2)
    return seg, np.hypot(seg[..., 0], seg[..., 1]) > _REL_EPS * scale


def _turning(seg: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(P,) total absolute angle between each non-degenerate segment and the previous non-degenerate one."""
    P, K = valid.shape
    if K < 2:
        return np.zeros(P)
    prev = np.maximum.accumulate(np.where(valid, np.arange(K), -1), axis=1)  # last valid segment at or before k
    k_prev = prev[:, :-1]  # for segment k+1, the last valid segment at or before k
    has = valid[:, 1:] & (k_prev >= 0)
    d0 = seg[np.arange(P)[:, None], np.maximum(k_prev, 0)]
    d1 = seg[:, 1:]
    ang = np.abs(np.arctan2(d0[..., 0] * d1[..., 1] - d0[..., 1] * d1[..., 0], (d0 * d1).sum(-1)))
    return np.where(has, ang, 0.0).sum(axis=1)


def polyline_turning(polylines: np.ndarray) -> np.ndarray:
    """(V, N) total absolute turning in radians of each projected polyline (V, N, S, 2): the per-polyline
    values whose mean is :func:`tangle_stats`' ``turning``."""
    p = np.asarray(_as_np(polylines), dtype=np.float64)
    if p.ndim != 4 or p.shape[-1] != 2 or 0 in p.shape:
        raise ValueError(f"polylines must be (V, N, S, 2) with V, N, S >= 1, got {p.shape}")
    if p.shape[2] < 2:
        return np.zeros(p.shape[:2])
    return _turning(*_segments(p, 1.0 + float(np.abs(p).max()))).reshape(p.shape[:2])


def _crossings(p: np.ndarray, valid: np.ndarray, scale: float, group: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate segment pairs of polylines ``p`` (V, N, S, 2) whose polylines share a ``group`` (V*N,), and
    which of them properly cross: (polyline of the first, polyline of the second, crossed), each (K,).
    Adjacent segments of one polyline (no non-degenerate segment strictly between them; they always
    touch) are left out."""
    n_poly, S = valid.shape[0], p.shape[2]
    poly_id, seg_id = np.nonzero(valid)  # non-degenerate segments only
    a = p.reshape(n_poly, S, 2)[poly_id, seg_id]
    b = p.reshape(n_poly, S, 2)[poly_id, seg_id + 1]
    i, j = _candidate_pairs(np.minimum(a, b), np.maximum(a, b), group[poly_id])
    ci, cj = poly_id[i], poly_id[j]
    n_valid_before = np.cumsum(valid, axis=1)  # number of valid segments at index <= k
    lo_s, hi_s = np.minimum(seg_id[i], seg_id[j]), np.maximum(seg_id[i], seg_id[j])
    between = n_valid_before[ci, np.maximum(hi_s - 1, 0)] - n_valid_before[ci, lo_s]
    keep = (ci != cj) | (between > 0)
    i, j, ci, cj = i[keep], j[keep], ci[keep], cj[keep]
    return ci, cj, _proper_intersections(a[i], b[i], a[j], b[j], tol=_REL_EPS * scale * scale)


def polyline_loops(polylines: np.ndarray) -> np.ndarray:
    """(V, N) bool: which projected polylines (V, N, S, 2) cross themselves, as :func:`tangle_stats`'
    ``loop_rate`` counts them (only a polyline's own segments are paired: linear in N)."""
    p = np.asarray(_as_np(polylines), dtype=np.float64)
    if p.ndim != 4 or p.shape[-1] != 2 or 0 in p.shape:
        raise ValueError(f"polylines must be (V, N, S, 2) with V, N, S >= 1, got {p.shape}")
    V, N, S, _ = p.shape
    looped = np.zeros(V * N, dtype=bool)
    if S >= 4:
        scale = 1.0 + float(np.abs(p).max())
        seg, valid = _segments(p, scale)
        # A polyline that crosses itself closes a polygon at the crossing, whose corner there turns by less than
        # pi: its other corners, turns of the polyline, make up more than 2 pi - pi. One that turns by at most pi in
        # all cannot cross itself, and only the others are paired (the same answer, a fraction of the pairs).
        may = np.flatnonzero(_turning(seg, valid) > np.pi - _LOOP_TURN_MARGIN)
        if len(may):
            q = p.reshape(V * N, 1, S, 2)[may]
            ci, _, hit = _crossings(q, valid[may], scale, np.arange(len(may)))
            looped[may[ci[hit]]] = True
    return looped.reshape(V, N)


def tangle_stats(polylines: np.ndarray) -> dict[str, float]:
    """Hook and loop statistics of projected curves (metrics.md "Tangle statistics").

    Args:
        polylines: (V, N, S, 2) pixel coordinates: N curves, each sampled at S points (metrics.md:
            64 uniform t), projected into V views. Numpy or torch.

    Returns:
        ``loop_rate``: share of the V*N (curve, view) polylines that cross themselves (two
        non-adjacent segments properly intersect); ``turning``: mean over (curve, view) of the
        total absolute turning angle in radians (straight 0, half circle pi); ``crossings``: mean
        over (curve, view) of the number of proper crossings with the *other* curves of the same
        view (each crossing counts for both curves). Zero-length segments (repeated samples) are
        skipped: turning is measured between consecutive non-degenerate segments, and segments
        separated only by degenerate ones count as adjacent. Crossings exactly through a sample
        point or collinear overlaps are not counted (measure zero for real curves).
    """
    p = np.asarray(_as_np(polylines), dtype=np.float64)
    if p.ndim != 4 or p.shape[-1] != 2:
        raise ValueError(f"polylines must be (V, N, S, 2), got {p.shape}")
    V, N, S, _ = p.shape
    if V == 0 or N == 0 or S == 0:
        raise ValueError(f"need at least one view, curve and sample, got {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("polylines contains NaN or inf")
    n_poly = V * N
    if S < 2:
        return {"loop_rate": 0.0, "turning": 0.0, "crossings": 0.0}

    scale = 1.0 + float(np.abs(p).max())
    seg, valid = _segments(p, scale)
    turning = float(_turning(seg, valid).mean())
    ci, cj, hit = _crossings(p, valid, scale, np.arange(n_poly) // N)  # one sweep over all views
    same = ci == cj
    looped = np.zeros(n_poly, dtype=bool)
    looped[ci[hit & same]] = True
    n_cross = int(np.count_nonzero(hit & ~same))
    return {"loop_rate": float(looped.mean()), "turning": turning,
            "crossings": float(2.0 * n_cross / n_poly)}


# ----------------------------------------------------------------------------------------------
# Hidden samples and visible-curve renders (line_*_visible)
# ----------------------------------------------------------------------------------------------

def hidden_samples(points: np.ndarray, eye: np.ndarray, scene: Any,
                   margin: float = HIDDEN_MARGIN) -> np.ndarray:
    """Which 3D samples the mesh hides from a camera centre.

    Args:
        points: (M, 3) world points (normalised frame).
        eye: (3,) camera centre.
        scene: ``open3d.t.geometry.RaycastingScene`` holding the mesh.
        margin: a sample is hidden when the ray from ``eye`` towards it (unit direction) hits the
            mesh more than ``margin`` (world units; metrics.md: 0.01) before reaching it.

    Returns:
        (M,) bool, True = hidden. A point at the eye itself is visible.
    """
    import open3d as o3d

    pts = np.asarray(_as_np(points), dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be (M, 3), got {pts.shape}")
    e = np.asarray(_as_np(eye), dtype=np.float64).reshape(-1)
    if e.shape != (3,):
        raise ValueError(f"eye must be (3,), got {e.shape}")
    if len(pts) == 0:
        return np.zeros(0, dtype=bool)
    vec = pts - e
    dist = np.linalg.norm(vec, axis=1)
    direction = vec / np.maximum(dist, 1e-12)[:, None]
    rays = np.concatenate([np.broadcast_to(e, pts.shape), direction], axis=1).astype(np.float32)
    t_hit = scene.cast_rays(o3d.core.Tensor(np.ascontiguousarray(rays)))["t_hit"].numpy()
    return (t_hit.astype(np.float64) < dist - float(margin)) & (dist > 1e-12)


def _visible_runs(vis: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maximal runs of >= 2 consecutive visible samples: (curve, first, last) index arrays.

    Args:
        vis: (N, S) bool.
    """
    N, S = vis.shape
    pad = np.zeros((N, 1), dtype=bool)
    v = np.concatenate([pad, vis, pad], axis=1).astype(np.int8)
    dv = np.diff(v, axis=1)  # +1 at a run start (index s), -1 just after a run end
    cs, s0 = np.nonzero(dv == 1)
    ce, s1 = np.nonzero(dv == -1)  # row-major order: runs pair up in order
    s1 = s1 - 1
    keep = s1 > s0  # a lone visible sample has no visible segment
    return cs[keep], s0[keep], s1[keep]


def render_visible_curves(curves_pts: Any, cameras: Sequence[Any], scene: Any,
                          width_at_512: float = 3.0, margin: float = HIDDEN_MARGIN):
    """Ink renders of sampled 3D curves with the parts hidden by the mesh left out.

    Each curve's samples are projected into every view; a segment between consecutive samples is
    drawn only when both ends are visible (:func:`hidden_samples`, and in front of the camera).
    Each run of visible segments is drawn as its own polyline (the samples outside the run
    collapse onto the run's ends), so a fully visible curve renders exactly as
    ``rasterize_polylines`` draws it.

    Args:
        curves_pts: torch (N, S, 3) curve samples in the normalised frame.
        cameras: V :class:`pipeline.geometry.cameras.Camera` sharing res and fov.
        scene: ``open3d.t.geometry.RaycastingScene`` of the mesh.
        width_at_512: stroke width in pixels at 512^2 (scaled with ``stroke_width_px``).
        margin: :func:`hidden_samples`' margin (world units; metrics.md: 0.01).

    Returns:
        torch (V, 1, R, R) ink in [0, 1] (R = the cameras' res), dtype and device of
        ``curves_pts`` (float32 if it is not floating point). No gradient.
    """
    import torch

    from pipeline.geometry.cameras import project
    from pipeline.raster import rasterize_polylines, stroke_width_px

    pts = curves_pts if isinstance(curves_pts, torch.Tensor) else torch.as_tensor(np.asarray(curves_pts))
    if pts.ndim != 3 or pts.shape[-1] != 3:
        raise ValueError(f"curves_pts must be (N, S, 3), got {tuple(pts.shape)}")
    if not pts.is_floating_point():
        pts = pts.float()
    cameras = list(cameras)
    if not cameras:
        raise ValueError("need at least one camera")
    res = int(cameras[0].res)
    width = stroke_width_px(res, width_at_512)
    V, (N, S) = len(cameras), pts.shape[:2]
    with torch.no_grad():
        pts = pts.detach()
        if N == 0 or S < 2:
            return torch.zeros(V, 1, res, res, dtype=pts.dtype, device=pts.device)
        uv, depth = project(pts, cameras)  # (V, N, S, 2), (V, N, S)
        flat = pts.reshape(-1, 3).cpu().numpy().astype(np.float64)
        in_front = (depth > 1e-6).cpu().numpy()
        per_view = []
        for v, cam in enumerate(cameras):
            vis = ~hidden_samples(flat, np.asarray(cam.eye, dtype=np.float64), scene, margin).reshape(N, S)
            c, s0, s1 = _visible_runs(vis & in_front[v])
            per_view.append((c, s0, s1))
        n_max = max(len(r[0]) for r in per_view)
        if n_max == 0:
            return torch.zeros(V, 1, res, res, dtype=pts.dtype, device=pts.device)
        # Padding runs are a single point far outside the canvas: the rasterizer culls them.
        far = -float(res) - 1000.0
        batch = torch.full((V, n_max, S, 2), far, dtype=uv.dtype, device=uv.device)
        k = torch.arange(S, device=uv.device)
        for v, (c, s0, s1) in enumerate(per_view):
            if len(c) == 0:
                continue
            ct = torch.as_tensor(c, device=uv.device)
            lo = torch.as_tensor(s0, device=uv.device).unsqueeze(1)
            hi = torch.as_tensor(s1, device=uv.device).unsqueeze(1)
            idx = torch.minimum(torch.maximum(k.unsqueeze(0), lo), hi)  # (n_runs, S) clamped
            batch[v, :len(c)] = uv[v, ct.unsqueeze(1), idx]
        return rasterize_polylines(batch, res, width)
