"""The final choice of curves from an over-complete pool, on the training views.

After stage II the curves of both stages are pooled with the raw candidates they started from (the lifted
outlines of every key view, stable-evidence chains, the naive contours); greedy selection of the same number
of curves maximises ``line F - lam * coverage`` measured on the *training* views, for a few values of ``lam``,
and :func:`choose` keeps a selected set only where it is no worse than the optimised curves on what the
precision guard protects (training-view line precision, coverage) and better on line F. Sweeping ``lam``
also traces the precision / coverage frontier of ``benchmarks/frontier.py``; greedy selection is not
optimal, so that frontier is what is reachable, not a proof of what is not.

Functional core, numpy only: :func:`pipeline.optimize.ink.ink_table` rasterises every candidate once into sparse
per-view pixel lists, :func:`surface_distances` gives every candidate's squared distance to the surface samples, and
:func:`greedy_select` / :func:`set_scores` / :func:`choose` work on those tables.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from ..checks import check_shape
from .ink import InkTable, concat_tables, ink_table, table_part

__all__ = ["InkTable", "ink_table", "surface_distances", "coverage_candidates", "curve_turning", "curve_loops",
           "curve_tangle", "set_scores", "greedy_select", "swap_refine", "choose"]


def surface_distances(curves: torch.Tensor, surface: np.ndarray, samples: int = 64) -> np.ndarray:
    """(N, P) squared distance from each surface sample (P, 3) to each candidate's ``samples`` points
    (:func:`pipeline.evidence.select.sample_sq_dists`)."""
    from ..evidence.select import sample_sq_dists
    from ..geometry.curves import evaluate

    check_shape(curves, ["N", "4", "3"], "curves")
    check_shape(surface, ["P", "3"], "surface")
    return sample_sq_dists(evaluate(curves.double(), samples), torch.as_tensor(np.asarray(surface))).numpy()


def coverage_candidates(surface: np.ndarray, d2: np.ndarray, *, n_seeds: int = 60,
                        radii: Sequence[float] = (0.15, 0.3), quantile: float = 0.8, points: int = 15) -> torch.Tensor:
    """Surface-hugging candidates through the worst-covered parts of the surface (for the final choice's pool
    with ``select_chords``, and the frontier's).

    Seeds are the furthest-point samples (starting at the worst,
    :func:`pipeline.geometry.curves.furthest_point_seeds`) of the surface samples whose squared distance ``d2``
    to the current curves is above its ``quantile``. Through each seed, for each radius, two chords of that
    half-length run along the principal axes of the surface samples within the radius; ``points`` points of a
    chord, each snapped to its nearest surface sample, are fitted by a cubic Bezier
    (:func:`pipeline.evidence.chains.fit_bezier`).

    Args:
        surface: (P, 3) surface samples (normalised frame); d2: (P,) their squared distance to the curves.
    Returns:
        (M, 4, 3) float32 control points, M <= 2 * n_seeds * len(radii); deterministic.
    """
    from scipy.spatial import cKDTree

    from ..evidence.chains import fit_bezier
    from ..geometry.curves import furthest_point_seeds

    check_shape(surface, ["P", "3"], "surface")
    check_shape(d2, [str(len(surface))], "d2")
    surface, d2 = np.asarray(surface, np.float64), np.asarray(d2, np.float64)
    unc = np.nonzero(d2 >= np.quantile(d2, quantile))[0]
    worst = int(np.argmax(d2[unc]))
    rest = furthest_point_seeds(surface[unc], min(int(n_seeds), len(unc)) - 1, existing=surface[unc][[worst]])
    seeds = unc[np.r_[worst, rest]]
    tree, out = cKDTree(surface), []
    for s in seeds:
        for rho in radii:
            near = surface[tree.query_ball_point(surface[s], float(rho))]
            if len(near) < 3:
                continue
            axes = np.linalg.svd(near - near.mean(0), full_matrices=False)[2][:2]
            for e in axes:
                path = surface[tree.query(surface[s] + np.linspace(-rho, rho, points)[:, None] * e)[1]]
                path = path[np.r_[True, np.linalg.norm(np.diff(path, axis=0), axis=1) > 1e-9]]
                if len(path) >= 5:
                    out.append(fit_bezier(path))
    return torch.as_tensor(np.stack(out) if out else np.zeros((0, 4, 3))).float()


def _polylines(curves: torch.Tensor, cameras: Sequence, samples: int) -> np.ndarray:
    """(V, N, S, 2) the curves (N, 4, 3) as projected polylines of ``samples`` points in every view."""
    from ..geometry.cameras import project
    from ..geometry.curves import evaluate

    check_shape(curves, ["N", "4", "3"], "curves")
    return project(evaluate(curves.double(), samples), cameras)[0].numpy()


def curve_turning(curves: torch.Tensor, cameras: Sequence, samples: int = 64) -> np.ndarray:
    """(N,) mean over the views of each curve's total absolute turning (radians) as a projected polyline of
    ``samples`` points: the ``turning`` of metrics.md, per curve
    (:func:`pipeline.evaluate.lines.polyline_turning`)."""
    from ..evaluate.lines import polyline_turning

    return polyline_turning(_polylines(curves, cameras, samples)).mean(axis=0)


def curve_loops(curves: torch.Tensor, cameras: Sequence, samples: int = 64, per_view: bool = False,
                chunk: int = 16) -> np.ndarray:
    """(N,) share of the views in which each curve, as a projected polyline of ``samples`` points, crosses
    itself: the ``loop_rate`` of metrics.md, per curve (:func:`pipeline.evaluate.lines.polyline_loops`); with
    ``per_view`` the (V, N) bool of which curve crosses itself in which view. ``chunk`` curves at a time (a
    polyline's loops are its own: the same values, in bounded memory over hundreds of views)."""
    from ..evaluate.lines import polyline_loops

    check_shape(curves, ["N", "4", "3"], "curves")
    looped = np.zeros((len(cameras), len(curves)), dtype=bool)
    for i in range(0, len(curves), chunk):
        looped[:, i : i + chunk] = polyline_loops(_polylines(curves[i : i + chunk], cameras, samples))
    return looped if per_view else looped.mean(axis=0)


def curve_tangle(curves: torch.Tensor, cameras: Sequence, samples: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """:func:`curve_turning` and :func:`curve_loops` of the same curves from one projection."""
    from ..evaluate.lines import polyline_loops, polyline_turning

    uv = _polylines(curves, cameras, samples)
    return polyline_turning(uv).mean(axis=0), polyline_loops(uv).mean(axis=0)


def _f(p: np.ndarray, r: np.ndarray, beta: float = 1.0) -> np.ndarray:
    """F_beta of precision ``p`` and recall ``r`` (F for beta 1), 0 where both are 0."""
    b2 = beta * beta
    return np.where(p + r > 0, (1.0 + b2) * p * r / np.maximum(b2 * p + r, 1e-12), 0.0)


def _per_view_scores(d: np.ndarray, g: np.ndarray, h: np.ndarray, n_lines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean over the last axis (views) of precision ``g / d`` and recall ``h / n_lines``, with
    :func:`set_scores`' conventions for empty views."""
    lines_v = n_lines > 0
    p = np.where(d > 0, g / np.maximum(d, 1), ~lines_v)
    r = np.where(lines_v, h / np.maximum(n_lines, 1), d == 0)
    return p.mean(-1), r.mean(-1)


def _bounds(n: int, turning: np.ndarray | None, allowed: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(n,) per-candidate turning (zeros without it) and which candidates may be taken (all without it)."""
    turn = np.zeros(n) if turning is None else np.asarray(turning, np.float64)
    ok = np.ones(n, bool) if allowed is None else np.asarray(allowed, bool)
    check_shape(turn, [str(n)], "turning")
    check_shape(ok, [str(n)], "allowed")
    return turn, ok


def set_scores(table: InkTable, d2: np.ndarray | None, chosen: Sequence[int]) -> dict[str, float]:
    """Line precision / recall / F of the union of ``chosen`` (mean over views, as in metrics.md) and the
    coverage (mean squared distance of the surface samples to the nearest chosen curve; None without d2)."""
    size = table.res * table.res
    drawn = np.zeros((table.views, size), bool)
    recalled = np.zeros((table.views, size), bool)
    sel = np.isin(table.cand, np.asarray(chosen, np.int64))
    drawn[table.view[sel], table.pix[sel]] = True
    hs = np.isin(table.hit_cand, np.asarray(chosen, np.int64))
    recalled[table.hit_view[hs], table.hit_pix[hs]] = True
    good = np.zeros((table.views, size), bool)
    good[table.view[sel & table.on_line], table.pix[sel & table.on_line]] = True
    p, r = _per_view_scores(drawn.sum(1), good.sum(1), recalled.sum(1), table.n_lines)
    out = {"precision": float(p), "recall": float(r)}
    out["f"] = float(_f(np.float64(out["precision"]), np.float64(out["recall"])))
    out["coverage"] = None if d2 is None or not len(chosen) else float(d2[list(chosen)].min(axis=0).mean())
    return out


def greedy_select(table: InkTable, d2: np.ndarray | None, n: int, lam: float = 0.0, beta: float = 1.0, *,
                  turning: np.ndarray | None = None, max_turning: float = np.inf,
                  allowed: np.ndarray | None = None) -> list[int]:
    """Up to ``n`` candidate indices, in the order greedy selection takes them: each step adds the
    candidate that maximises ``F_beta - lam * coverage`` of the set so far (F_beta of the mean precision and
    recall over the views, scored as :func:`set_scores` does; ``beta`` < 1 weighs precision more, 1 is F;
    ``d2`` (N, P) from :func:`surface_distances`, ignored when ``lam`` is 0 or it is None). Ties go to the
    lower index.

    Only ``allowed`` (N,) candidates are taken (default all), and with ``turning`` (N,) (each candidate's
    mean turning, :func:`curve_turning`) only those that keep the mean turning of the set at most
    ``max_turning``: a set may hold a few wiggly strokes among straight ones, not only wiggly ones. Fewer
    than ``n`` come back when no candidate is left that may be taken."""
    if not beta > 0:
        raise ValueError(f"beta must be > 0, got {beta}")
    N, V, size = table.n, table.views, table.res * table.res
    drawn = np.zeros((V, size), bool)
    recalled = np.zeros((V, size), bool)
    good, n_drawn, n_hit = np.zeros(V), np.zeros(V), np.zeros(V)
    use_cov = d2 is not None and lam > 0
    cur = np.full(d2.shape[1], np.inf) if use_cov else None
    slot = table.cand * V + table.view
    hslot = table.hit_cand * V + table.hit_view
    turn, ok = _bounds(N, turning, allowed)
    t_sum = 0.0
    chosen: list[int] = []
    for _ in range(min(int(n), N)):
        new = ~drawn[table.view, table.pix]
        nd = np.bincount(slot, weights=new, minlength=N * V).reshape(N, V)
        ng = np.bincount(slot, weights=new & table.on_line, minlength=N * V).reshape(N, V)
        nh = np.bincount(hslot, weights=~recalled[table.hit_view, table.hit_pix], minlength=N * V).reshape(N, V)
        score = _f(*_per_view_scores(n_drawn + nd, good + ng, n_hit + nh, table.n_lines), beta)
        if use_cov:
            score = score - lam * np.minimum(cur[None], d2).mean(1)
        score[chosen] = -np.inf
        score[~ok | ((t_sum + turn) / (len(chosen) + 1) > max_turning)] = -np.inf
        j = int(np.argmax(score))
        if score[j] == -np.inf:
            break
        chosen.append(j)
        t_sum += float(turn[j])
        mine = table.cand == j
        drawn[table.view[mine], table.pix[mine]] = True
        hm = table.hit_cand == j
        recalled[table.hit_view[hm], table.hit_pix[hm]] = True
        good, n_drawn, n_hit = good + ng[j], n_drawn + nd[j], n_hit + nh[j]
        if use_cov:
            cur = np.minimum(cur, d2[j])
    return chosen


def swap_refine(table: InkTable, d2: np.ndarray, start: Sequence[int], *, p_min: float, c_max: float,
                f_min: float = 0.0, lam: float = 0.0, turning: np.ndarray | None = None,
                max_turning: float = np.inf, mu: float = 0.0, allowed: np.ndarray | None = None,
                max_swaps: int = 50) -> tuple[list[int], list[dict]]:
    """Local search from the set ``start``: each step makes the one swap (a chosen curve out, another
    candidate in) that most raises the training-view ``line F - lam * coverage - mu * mean turning`` of the
    set (``mu`` in 1 / rad; the turning term needs ``turning``), among the swaps that keep its line precision
    >= ``p_min``, its line F >= ``f_min``, its coverage <= ``c_max`` and, with ``turning`` (N,), its mean
    turning <= ``max_turning``, and take only ``allowed`` (N,) candidates; it stops when no swap raises the
    objective by more than 1e-6, or after ``max_swaps``. All swaps of a step are scored at once from per-view
    pixel counts (a pixel inked by one chosen curve alone is lost when that curve leaves); memory grows with
    len(start) * N * V.

    Args:
        table: the pool's :func:`ink_table`; d2: (N, P) :func:`surface_distances`; start: distinct indices.
    Returns:
        the refined set (same size; the swapped-in curve takes the place of the one it replaces) and one
        record per swap: ``out``, ``in`` and the set's ``precision``, ``recall``, ``f``, ``coverage`` after it.
    """
    N, V, size = table.n, table.views, table.res * table.res
    chosen = [int(c) for c in start]
    n = len(chosen)
    if n == 0 or len(set(chosen)) != n:
        raise ValueError("start must be a non-empty set of distinct candidate indices")
    check_shape(d2, [str(N), "P"], "d2")
    turn, ok = _bounds(N, turning, allowed)
    on = np.zeros((V, size), bool)
    on[table.view[table.on_line], table.pix[table.on_line]] = True
    slot, hslot = table.cand * V + table.view, table.hit_cand * V + table.hit_view
    history: list[dict] = []
    for _ in range(int(max_swaps)):
        pos = np.full(N, -1, np.int64)
        pos[chosen] = np.arange(n)
        # per pixel: how many chosen curves ink it (recall it), and which one when it is one
        own, hown = np.full((V, size), -1, np.int32), np.full((V, size), -1, np.int32)
        sel = pos[table.cand] >= 0
        cnt = np.bincount(table.view[sel] * size + table.pix[sel], minlength=V * size).reshape(V, size)
        own[table.view[sel], table.pix[sel]] = pos[table.cand[sel]]
        hs = pos[table.hit_cand] >= 0
        hcnt = np.bincount(table.hit_view[hs] * size + table.hit_pix[hs], minlength=V * size).reshape(V, size)
        hown[table.hit_view[hs], table.hit_pix[hs]] = pos[table.hit_cand[hs]]
        drawn = cnt > 0
        D, G, H = drawn.sum(1), (drawn & on).sum(1), (hcnt > 0).sum(1)
        # what each chosen curve alone inks (recalls): lost when it leaves
        lone_v, lone_p = np.nonzero(cnt == 1)
        k = own[lone_v, lone_p].astype(np.int64)
        Ed = np.bincount(k * V + lone_v, minlength=n * V).reshape(n, V)
        Eg = np.bincount(k * V + lone_v, weights=on[lone_v, lone_p], minlength=n * V).reshape(n, V)
        hv, hp = np.nonzero(hcnt == 1)
        Eh = np.bincount(hown[hv, hp].astype(np.int64) * V + hv, minlength=n * V).reshape(n, V)
        # what each candidate adds to the whole set ...
        new = ~drawn[table.view, table.pix]
        Nd = np.bincount(slot, weights=new, minlength=N * V).reshape(N, V)
        Ng = np.bincount(slot, weights=new & table.on_line, minlength=N * V).reshape(N, V)
        hnew = hcnt[table.hit_view, table.hit_pix] == 0
        Nh = np.bincount(hslot, weights=hnew, minlength=N * V).reshape(N, V)
        # ... and gets back of what the leaving curve alone inked (recalled)
        lone = cnt[table.view, table.pix] == 1
        kk = own[table.view, table.pix][lone].astype(np.int64) * (N * V) + slot[lone]
        Pd = np.bincount(kk, minlength=n * N * V).reshape(n, N, V)
        Pg = np.bincount(kk, weights=table.on_line[lone], minlength=n * N * V).reshape(n, N, V)
        hl = hcnt[table.hit_view, table.hit_pix] == 1
        Ph = np.bincount(hown[table.hit_view, table.hit_pix][hl].astype(np.int64) * (N * V) + hslot[hl],
                         minlength=n * N * V).reshape(n, N, V)
        p, r = _per_view_scores(D - Ed[:, None] + Nd[None] + Pd, G - Eg[:, None] + Ng[None] + Pg,
                                H - Eh[:, None] + Nh[None] + Ph, table.n_lines)
        f = _f(p, r)
        # coverage after each swap: the nearest of the others (second nearest where the leaver was nearest)
        M = d2[chosen]
        near = np.argmin(M, axis=0)
        two = np.partition(M, 1, axis=0)[:2] if n > 1 else np.vstack([M, np.full_like(M, np.inf)])
        # = mean of min(rest_i, d2[j]) with rest_i the nearest of the others: min(two[0], d2[j]) everywhere,
        # corrected on the samples whose nearest is the leaver i (they partition the samples: two passes, not n)
        base = np.minimum(two[0][None], d2)
        total = base.sum(1)
        cov = np.empty((n, N))
        for i in range(n):
            idx = np.flatnonzero(near == i)
            fix = (np.minimum(two[1][idx][None], d2[:, idx]) - base[:, idx]).sum(1) if len(idx) else 0.0
            cov[i] = (total + fix) / d2.shape[1]
        mean_turn = (turn[chosen].sum() - turn[chosen][:, None] + turn[None]) / n
        feasible = (p >= p_min) & (f >= f_min) & (cov <= c_max) & (mean_turn <= max_turning) & ok[None]
        obj = np.where(feasible, f - lam * cov - mu * mean_turn, -np.inf)
        obj[:, chosen] = -np.inf
        cur = _f(*_per_view_scores(D, G, H, table.n_lines)) - lam * two[0].mean() - mu * turn[chosen].mean()
        i, j = np.unravel_index(int(np.argmax(obj)), obj.shape)
        if not obj[i, j] > cur + 1e-6:
            break
        history.append({"out": chosen[i], "in": int(j), "precision": float(p[i, j]), "recall": float(r[i, j]),
                        "f": float(f[i, j]), "coverage": float(cov[i, j])})
        chosen[i] = int(j)
    return chosen, history


def choose(table: InkTable, d2: np.ndarray, current: Sequence[int], lams: Sequence[float], *, floor: float,
           target: float, turning: np.ndarray | None = None, max_turning: float = np.inf,
           allowed: np.ndarray | None = None, swaps: int = 0, swap_lam: float = 0.0, swap_mu: float = 0.0
           ) -> tuple[list[int], dict]:
    """The curve set to keep: ``current`` (the optimised curves' indices) or one greedy set per ``lam``,
    then refined by up to ``swaps`` :func:`swap_refine` swaps.

    The bounds: training-view line precision at least ``min(floor, precision of current)``, coverage at
    most ``max(target, coverage of current)`` and, with ``turning`` (N,), mean turning at most
    ``max(max_turning, mean turning of current)``; only ``allowed`` (N,) candidates join (greedy sets are
    built under the same turning cap and ``allowed``). A greedy set of ``len(current)`` curves within the
    bounds replaces ``current`` when its line F is higher (of several, the highest; ties: current); the
    swaps then maximise ``line F - swap_lam * coverage - swap_mu * mean turning`` within the same bounds and
    never bring line F below that of ``current``: coverage is bought with nothing the lines lose.

    Returns:
        the kept indices and a record: the scores of current, of each greedy set and of the kept set, which
        start was kept, and the swaps made.
    """
    cur = list(current)
    base = set_scores(table, d2, cur)
    p_min, c_max = min(float(floor), base["precision"]), max(float(target), base["coverage"])
    cap = np.inf if turning is None else max(float(max_turning), float(np.asarray(turning)[cur].mean()))
    best, best_f, kept = cur, base["f"], "optimised"
    record: dict = {"optimised": base, "greedy": {}}
    for lam in lams:
        chosen = greedy_select(table, d2, len(cur), float(lam), turning=turning, max_turning=cap, allowed=allowed)
        sc = set_scores(table, d2, chosen)
        record["greedy"][f"{float(lam):g}"] = sc
        if len(chosen) == len(cur) and sc["precision"] >= p_min and sc["coverage"] <= c_max and sc["f"] > best_f:
            best, best_f, kept = chosen, sc["f"], f"{float(lam):g}"
    record["kept"] = kept
    record["swaps"] = []
    if swaps > 0:
        best, record["swaps"] = swap_refine(table, d2, best, p_min=p_min, c_max=c_max, f_min=base["f"],
                                            lam=float(swap_lam), mu=float(swap_mu),
                                            turning=turning, max_turning=cap, allowed=allowed, max_swaps=swaps)
    record["final"] = set_scores(table, d2, best)
    return best, record
