"""Chains through stable 3D line evidence and the cubic Béziers fitted to them (a stage's initial curves).

Pipeline of :func:`evidence_curves`:

1. keep the evidence points with ``stability >= min_weight`` (optionally one kind), thin them on a
   ``voxel`` grid (one representative per cell: its most stable point), so the tube of nearly
   coincident points that many views lift for one line becomes a single file of points;
2. :func:`trace_chains`: a k-nearest-neighbour graph (edges up to ``max_edge``), its minimum spanning
   forest, peeled into paths: every round takes the longest path (tree diameter) of every remaining
   tree, and the side branches it leaves become trees of the next round; each path is split where
   its direction turns by more than ``max_turn_deg``;
3. :func:`fit_bezier` on every chain (least squares over chord-length parameters, ends pinned,
   a few Newton parameter corrections); a chain the curve misses by more than ``fit_tol`` is split at
   its worst point and refitted (recursively), so long or wiggly chains give several curves;
4. the candidate curves are ranked by ``length x mean stability`` (``select="score"``) or by greedy
   coverage of the surface (``select="coverage"``, :mod:`pipeline.evidence.select`) and taken in that
   order, skipping one whose samples lie mostly (``> nms_overlap``) within ``nms_dist`` of curves
   already taken (the same line traced twice), up to the budget.

Fallback: when the evidence does not support ``n_curves`` curves (few stable points, short chains),
:func:`evidence_curves` returns fewer (possibly zero) curves; the caller fills the rest of the budget,
e.g. with :func:`pipeline.geometry.curves.furthest_point_seeds` away from the returned curves.
Everything is deterministic for a given ``seed`` (which only draws the subset when the evidence has
more than ``max_points`` points).
"""

from __future__ import annotations


import numpy as np
from scipy import sparse
from scipy.sparse import csgraph
import torch
from scipy.spatial import cKDTree

from ..geometry.curves import evaluate

__all__ = ["bezier_points", "fit_bezier", "thin_points", "trace_chains", "split_fit", "fit_pieces", "suppress_duplicates",
           "evidence_curves"]


def _bernstein(t: np.ndarray) -> np.ndarray:
    """(S,) -> (S, 4) cubic Bernstein basis: :func:`pipeline.geometry.curves.bernstein`'s formula in numpy (the
    same float64 operations in the same order, so the same values, without a tensor round trip per call)."""
    t = np.asarray(t, dtype=np.float64)
    s = 1.0 - t
    out = np.empty(t.shape + (4,))
    out[..., 0], out[..., 1], out[..., 2], out[..., 3] = s * s * s, 3.0 * s * s * t, 3.0 * s * t * t, t * t * t
    return out


def bezier_points(ctrl: np.ndarray, t: np.ndarray | int) -> np.ndarray:
    """Points of one cubic Bézier (4, 3) at parameters ``t`` (S,) or ``linspace(0, 1, t)``: (S, 3), through
    :func:`pipeline.geometry.curves.evaluate`."""
    c = torch.from_numpy(np.asarray(ctrl, dtype=np.float64).reshape(1, 4, 3))
    tt = int(t) if isinstance(t, (int, np.integer)) else torch.from_numpy(np.asarray(t, dtype=np.float64))
    return evaluate(c, tt)[0].numpy()


def _chord_params(x: np.ndarray) -> np.ndarray:
    seg = np.linalg.norm(np.diff(x, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    return cum / cum[-1] if cum[-1] > 0 else np.linspace(0.0, 1.0, len(x))


def fit_bezier(points: np.ndarray, *, iters: int = 50, tol: float = 1e-6, return_info: bool = False):
    """Least-squares cubic Bézier through ordered points, ends pinned to the first and last point.

    Parameters start at the normalised chord length; each of up to ``iters`` corrections moves every
    inner parameter by one Newton step towards the closest point of the current curve (clamped to
    [0, 1]) and refits P1, P2 (Schneider's scheme), stopping early once no parameter moves by more
    than ``tol``. The alternation converges linearly: on exact samples of a curve at non-uniform
    parameters the control points are off by 0.18 with chord length alone, 0.07 after 8 corrections,
    0.004 after 32 (cheap: a 2-unknown least-squares solve each).

    Args:
        points: (M, 3) ordered points, M >= 2 (M < 4: the control points are spread on the chord).

    Returns:
        (4, 3) float64 control points; with ``return_info`` also ``{"t": (M,), "max_err", "rms_err"}``
        (distances from the points to the curve at their parameters).
    """
    x = np.asarray(points, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or len(x) < 2:
        raise ValueError(f"points must be (M, 3) with M >= 2, got {x.shape}")
    p0, p3 = x[0], x[-1]
    t = _chord_params(x)
    if len(x) < 4:
        ctrl = np.stack([p0, p0 + (p3 - p0) / 3.0, p0 + 2.0 * (p3 - p0) / 3.0, p3])
    else:
        ctrl, converged = None, False
        for it in range(iters + 1):
            B = _bernstein(t)
            rhs = x - np.outer(B[:, 0], p0) - np.outer(B[:, 3], p3)
            sol, *_ = np.linalg.lstsq(B[:, 1:3], rhs, rcond=None)
            ctrl = np.stack([p0, sol[0], sol[1], p3])
            if it == iters or converged:
                break
            # Newton step on f(t) = (B(t) - x) . B'(t) for the inner points.
            d1 = 3.0 * np.diff(ctrl, axis=0)                 # (3, 3) control points of B'
            d2 = 2.0 * np.diff(d1, axis=0)                   # (2, 3) of B''
            s = 1.0 - t
            q = B @ ctrl
            q1 = np.stack([s * s, 2 * s * t, t * t], axis=1) @ d1
            q2 = np.stack([s, t], axis=1) @ d2
            num = ((q - x) * q1).sum(1)
            den = (q1 * q1).sum(1) + ((q - x) * q2).sum(1)
            step = np.where(np.abs(den) > 1e-12, num / np.where(np.abs(den) > 1e-12, den, 1.0), 0.0)
            t_new = np.clip(t - step, 0.0, 1.0)
            t_new[0], t_new[-1] = 0.0, 1.0
            converged = float(np.abs(t_new - t).max()) < tol     # refit once more, then stop
            t = t_new
    if not return_info:
        return ctrl
    err = np.linalg.norm(bezier_points(ctrl, t) - x, axis=1)
    return ctrl, {"t": t, "max_err": float(err.max()), "rms_err": float(np.sqrt((err ** 2).mean()))}


def thin_points(points: np.ndarray, weights: np.ndarray, voxel: float) -> np.ndarray:
    """Indices of one point per ``voxel`` grid cell (its highest weight, ties: lowest index), sorted."""
    if voxel <= 0 or len(points) == 0:
        return np.arange(len(points))
    key = np.floor(np.asarray(points, dtype=np.float64) / voxel).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    order = np.lexsort((np.arange(len(points)), -np.asarray(weights, dtype=np.float64), inv))
    first = np.ones(len(order), dtype=bool)
    first[1:] = inv[order[1:]] != inv[order[:-1]]
    return np.sort(order[first])


def _argmax_per_label(values: np.ndarray, lab: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """For every label among ``lab[mask]`` (ascending), the index of its largest value (ties: lowest index)."""
    idx = np.flatnonzero(mask)
    order = np.lexsort((idx, -values[idx], lab[idx]))
    first = np.ones(len(order), dtype=bool)
    first[1:] = lab[idx[order[1:]]] != lab[idx[order[:-1]]]
    return idx[order[first]]


def _tree_paths(tree: sparse.csr_matrix, nodes: np.ndarray, min_points: int) -> list[np.ndarray]:
    """Peel a forest into paths: each round, the diameter path of every tree with >= min_points nodes."""
    n = tree.shape[0]
    alive = np.ones(n, dtype=bool)
    paths: list[np.ndarray] = []
    sym = (tree + tree.T).tocsr()
    while True:
        idx = np.flatnonzero(alive)
        if len(idx) < min_points:
            break
        sub = sym[idx][:, idx]
        ncomp, lab = csgraph.connected_components(sub, directed=False)
        sizes = np.bincount(lab, minlength=ncomp)
        big = np.flatnonzero(sizes >= min_points)
        # Nodes of small trees can never form a chain: drop them.
        alive[idx[sizes[lab] < min_points]] = False
        if len(big) == 0:
            break
        # Trees are disjoint: one multi-source Dijkstra (min_only) measures every tree from its root.
        is_big = np.isin(lab, big)
        roots = np.array([np.flatnonzero(lab == c)[0] for c in big])
        dist = csgraph.dijkstra(sub, directed=False, indices=roots, min_only=True)
        ends_a = _argmax_per_label(dist, lab, is_big)
        dist_a, pred, _src = csgraph.dijkstra(sub, directed=False, indices=ends_a, min_only=True,
                                              return_predecessors=True)
        ends_b = _argmax_per_label(dist_a, lab, is_big)
        for b in ends_b:
            path = [int(b)]
            while pred[path[-1]] >= 0:
                path.append(int(pred[path[-1]]))
            path = np.array(path[::-1], dtype=np.int64)
            alive[idx[path]] = False
            if len(path) >= min_points:
                paths.append(nodes[idx[path]])
    return paths


def _split_turns(x: np.ndarray, max_turn_deg: float, turn_len: float) -> list[tuple[int, int]]:
    """Split an ordered polyline where its direction turns sharply.

    The direction before / after point i is measured over the arc length ``turn_len`` (to the
    interpolated points at ``s_i -/+ turn_len``), so the zigzag of a chain through a tube of points
    does not count as turning. Cuts go at the sharpest turns first, at least ``turn_len`` apart;
    the pieces share their cut point. Returns ``[(start, stop), ...]`` slices.
    """
    m = len(x)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(x, axis=0), axis=1))])
    if m < 3 or s[-1] < 2 * turn_len:
        return [(0, m)]
    i = np.flatnonzero((s >= turn_len) & (s <= s[-1] - turn_len))
    if len(i) == 0:
        return [(0, m)]
    before = np.stack([np.interp(s[i] - turn_len, s, x[:, d]) for d in range(3)], axis=1)
    after = np.stack([np.interp(s[i] + turn_len, s, x[:, d]) for d in range(3)], axis=1)
    a, b = x[i] - before, after - x[i]
    cos = (a * b).sum(1) / np.maximum(np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1), 1e-12)
    ang = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    cuts: list[int] = []
    cand = np.flatnonzero(ang > max_turn_deg)
    for j in cand[np.argsort(-ang[cand], kind="stable")]:      # sharpest first, then suppress neighbours
        k = int(i[j])
        if all(abs(s[k] - s[c]) >= turn_len for c in cuts):
            cuts.append(k)
    bounds = [0] + sorted(cuts) + [m - 1]
    return [(bounds[q], bounds[q + 1] + 1) for q in range(len(bounds) - 1)]


def trace_chains(points: np.ndarray, weights: np.ndarray, *, min_weight: float = 0.3, knn: int = 8,
                 max_edge: float | None = None, max_turn_deg: float = 60.0, turn_len: float = 0.05,
                 min_points: int = 6, voxel: float = 0.0) -> list[np.ndarray]:
    """Ordered chains of evidence points along lines (steps 1 and 2 of the module docstring).

    Args:
        points: (P, 3) evidence points. weights: (P,) their stability (or any weight in [0, 1]).
        min_weight: points below are not used.
        knn: neighbours per point in the graph.
        max_edge: longest graph edge (world units); None = 4 x the median nearest-neighbour distance
            of the used points. Gaps longer than this end a chain.
        max_turn_deg, turn_len: a chain is cut where its direction over the arc length ``turn_len``
            before and after a point differs by more than ``max_turn_deg`` (:func:`_split_turns`).
        min_points: shortest chain kept (points).
        voxel: thin the used points to one per cell first (:func:`thin_points`); 0 = no thinning.

    Returns:
        list of int64 index arrays into ``points``, each ordered along its chain (longest first).
    """
    pts = np.asarray(points, dtype=np.float64)
    w = np.asarray(weights, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or w.shape != (len(pts),):
        raise ValueError(f"points (P, 3) and weights (P,) expected, got {pts.shape} and {w.shape}")
    use = np.flatnonzero(w >= min_weight)
    if voxel > 0:
        use = use[thin_points(pts[use], w[use], voxel)]
    if len(use) < max(2, min_points):
        return []
    x = pts[use]
    k = min(int(knn) + 1, len(x))
    dist, nbr = cKDTree(x).query(x, k=k)
    dist, nbr = dist[:, 1:], nbr[:, 1:]
    if max_edge is None:
        nn = dist[:, 0][np.isfinite(dist[:, 0])]
        max_edge = 4.0 * float(np.median(nn)) if len(nn) else 0.0
    keep = np.isfinite(dist) & (dist <= max_edge) & (dist > 0)
    rows = np.repeat(np.arange(len(x)), k - 1)[keep.ravel()]
    g = sparse.coo_matrix((dist.ravel()[keep.ravel()], (rows, nbr.ravel()[keep.ravel()])), shape=(len(x),) * 2)
    g = g.tocsr()
    g = g.maximum(g.T)
    tree = csgraph.minimum_spanning_tree(g).tocsr()
    chains = []
    for path in _tree_paths(tree, np.arange(len(x)), min_points):
        for a, b in _split_turns(x[path], max_turn_deg, turn_len):
            if b - a >= min_points:
                chains.append(use[path[a:b]])
    chains.sort(key=lambda c: -len(c))
    return chains


def split_fit(x: np.ndarray, *, fit_tol: float, min_points: int, iters: int = 10) -> list[tuple[np.ndarray, int, int]]:
    """Fit a Bézier to an ordered chain; split at the worst point (recursively) while the fit misses
    a point by more than ``fit_tol``. Returns ``[(ctrl (4, 3), start, stop), ...]`` along the chain."""
    ctrl, info = fit_bezier(x, iters=iters, return_info=True)
    m = len(x)
    if info["max_err"] <= fit_tol or m < 2 * min_points:
        return [(ctrl, 0, m)]
    err = np.linalg.norm(bezier_points(ctrl, info["t"]) - x, axis=1)
    err[:min_points] = -1.0
    err[m - min_points:] = -1.0
    cut = int(np.argmax(err)) if err.max() >= 0 else m // 2
    left = split_fit(x[:cut + 1], fit_tol=fit_tol, min_points=min_points, iters=iters)
    right = split_fit(x[cut:], fit_tol=fit_tol, min_points=min_points, iters=iters)
    return left + [(c, a + cut, b + cut) for c, a, b in right]


def fit_pieces(x: np.ndarray, *, fit_tol: float, min_points: int, min_length: float
               ) -> list[tuple[np.ndarray, float, int, int]]:
    """The :func:`split_fit` pieces of an ordered chain (M, 3) at least ``min_length`` long, as
    ``(samples (32, 3) of the piece's curve, its length, start, stop)``. Quick fits (10 corrections) decide
    the splits; a caller refits the pieces it takes with :func:`fit_bezier` on ``x[start:stop]``."""
    out = []
    for ctrl, a, b in split_fit(x, fit_tol=fit_tol, min_points=min_points, iters=10):
        samples = bezier_points(ctrl, 32)
        length = float(np.linalg.norm(np.diff(samples, axis=0), axis=1).sum())
        if length >= min_length:
            out.append((samples, length, a, b))
    return out


def _moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Points (M, 3) of an ordered chain averaged over ``window`` neighbours (shrinking at the ends)."""
    if window <= 1 or len(x) < 3:
        return x
    h = window // 2
    c = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    lo = np.clip(np.arange(len(x)) - h, 0, len(x))
    hi = np.clip(np.arange(len(x)) + h + 1, 0, len(x))
    return (c[hi] - c[lo]) / (hi - lo)[:, None]


def suppress_duplicates(samples: list[np.ndarray], order, n: int, nms_dist: float, nms_overlap: float) -> list[int]:
    """Indices of at most ``n`` curves taken in ``order``, skipping one whose samples (S, 3) lie mostly
    (``> nms_overlap``) within ``nms_dist`` of the samples of the curves taken before it."""
    taken: list[int] = []
    taken_samples = np.zeros((0, 3))
    tree = None
    for i in order:
        if len(taken) >= n:
            break
        if tree is not None:
            d, _ = tree.query(samples[i])
            if (d <= nms_dist).mean() > nms_overlap:
                continue
        taken.append(i)
        taken_samples = np.concatenate([taken_samples, samples[i]])
        tree = cKDTree(taken_samples)
    return taken


def evidence_curves(ev: dict, n_curves: int, *, seed: int = 0, kinds=None, min_weight: float = 0.3,
                    voxel: float = 0.015, knn: int = 8, max_edge: float | None = None,
                    max_turn_deg: float = 60.0, turn_len: float = 0.05, min_points: int = 6,
                    fit_tol: float = 0.02, min_length: float = 0.05, nms_dist: float = 0.02,
                    nms_overlap: float = 0.5, max_points: int = 60000, select: str = "score",
                    surface: np.ndarray | None = None, placed: np.ndarray | None = None, cover_cap: float = 0.25,
                    smooth: int = 0, return_info: bool = False):
    """Initial curves of a stage from its 3D line evidence (see the module docstring).

    Args:
        ev: evidence dict (``points``, ``stability``, ``kind``; :mod:`pipeline.evidence.stability`).
        n_curves: budget; at most this many curves are returned.
        seed: draws the subset of ``max_points`` points when there are more.
        kinds: evidence kinds used (e.g. ``[KIND_GEOMETRY]`` for stage I); None = all.
        min_weight: least stability of a used point.
        voxel, knn, max_edge, max_turn_deg, turn_len, min_points: :func:`trace_chains`.
        fit_tol: a chain is split until its curve passes within this distance of all its points.
        min_length: shortest curve kept (arc length, world units).
        nms_dist, nms_overlap: a curve with more than ``nms_overlap`` of its 32 samples within
            ``nms_dist`` of the curves taken before it is skipped.
        select: ``"score"`` (step 4: length x mean stability first) or ``"coverage"``
            (:func:`pipeline.evidence.select.select_coverage` over ``surface``, weighted by mean stability).
        surface: (P, 3) surface samples, needed by ``select="coverage"``.
        placed: (M, 3) samples of curves already placed (coverage selection counts them as drawn).
        cover_cap: the coverage selection's ``cap``.
        smooth: moving-average window (points) applied along each chain before fitting (0 = none).
        return_info: also return a dict (candidate count, scores, point indices of each curve).

    Returns:
        float32 tensor (k, 4, 3), ``k <= n_curves`` curves, best first; ``k < n_curves`` (possibly 0)
        when the evidence does not support more: the caller fills the remaining budget.
    """
    pts = np.asarray(ev["points"], dtype=np.float64)
    w = np.asarray(ev["stability"], dtype=np.float64)
    sel = np.arange(len(pts))
    if kinds is not None:
        sel = sel[np.isin(np.asarray(ev["kind"])[sel], list(kinds))]
    sel = sel[w[sel] >= min_weight]
    if len(sel) > max_points:
        rng = np.random.default_rng(seed)
        sel = np.sort(rng.choice(sel, size=max_points, replace=False))
    info = {"points_used": int(len(sel)), "chains": 0, "candidates": 0, "scores": [], "members": []}
    cands = []
    if n_curves > 0 and len(sel) >= min_points:
        chains = trace_chains(pts[sel], w[sel], min_weight=min_weight, knn=knn, max_edge=max_edge,
                              max_turn_deg=max_turn_deg, turn_len=turn_len, min_points=min_points,
                              voxel=voxel)
        info["chains"] = len(chains)
        for ch in chains:
            x = _moving_average(pts[sel[ch]], smooth)
            for samples, length, a, b in fit_pieces(x, fit_tol=fit_tol, min_points=min_points, min_length=min_length):
                members = sel[ch[a:b]]
                cands.append((length * float(w[members].mean()), samples, members, x[a:b]))
    info["candidates"] = len(cands)
    if select not in ("score", "coverage"):
        raise ValueError(f"select must be 'score' or 'coverage', got {select!r}")
    if select == "coverage" and surface is None:
        raise ValueError("select='coverage' needs surface samples")
    if select == "coverage" and cands:
        from .select import select_coverage

        order = select_coverage(np.stack([c[1] for c in cands]), np.array([float(w[c[2]].mean()) for c in cands]),
                                surface, n_curves, placed=placed, cap=cover_cap, min_gain=1e-7)
    else:
        order = sorted(range(len(cands)), key=lambda i: (-cands[i][0], i))
    taken = suppress_duplicates([c[1] for c in cands], order, n_curves, nms_dist, nms_overlap)
    ctrls = [fit_bezier(cands[i][3]) for i in taken]
    curves = torch.from_numpy(np.stack(ctrls).astype(np.float32)) if taken \
        else torch.zeros((0, 4, 3), dtype=torch.float32)
    if not return_info:
        return curves
    info["scores"] = [float(cands[i][0]) for i in taken]
    info["members"] = [cands[i][2] for i in taken]
    return curves, info
