"""Texture strokes: which candidates on the surface's colour edges join the kept geometric curves.

The geometric curves are kept as they are; candidates (curves fitted to chains of the colour-edge points the
curves do not draw) are added greedily. A texture stroke is ink off the shape's lines, so nearly every one costs
geometric line F (against the Freestyle lines of the training views) and buys colour edge drawn (the share of the
points within ``radius`` of a curve). Each step takes the candidate with the best exchange rate, colour edge
gained over geometric F lost (a loss below :data:`MIN_LOSS` counts as that), among those that keep the geometric
F within ``max_loss`` of the kept curves' own; at most ``max_new`` are added. (Taking the largest gain instead
spends the same loss on fewer strokes.) Measured at 93f2a3c (2026-12-18): with the gain counted in line F against the
training views' Freestyle and albedo texture lines instead, spot's texture_recall is 0.47 instead of 0.57 for a
larger loss (``benchmarks/results/texture-cpu.md``).

Numpy only, on an :class:`pipeline.optimize.ink.InkTable` of the curves against the Freestyle lines and the
points each candidate draws.
"""

from __future__ import annotations

import numpy as np

from .ink import InkTable
from .select import _f, _per_view_scores

__all__ = ["SetCounts", "add_texture_strokes", "drawn_points", "MIN_LOSS"]

#: the smallest geometric line F loss an exchange rate divides by (a stroke that costs nothing is not infinitely good)
MIN_LOSS = 1e-4


class SetCounts:
    """Per-view counts of a growing set of candidates in one table: drawn pixels, drawn pixels on a line,
    recalled line pixels (what :func:`pipeline.optimize.select.set_scores` counts), updated one candidate at a
    time."""

    def __init__(self, table: InkTable, chosen) -> None:
        self.t = table
        size = table.res * table.res
        self.drawn = np.zeros((table.views, size), bool)
        self.recalled = np.zeros((table.views, size), bool)
        self.n_drawn, self.good, self.n_hit = (np.zeros(table.views) for _ in range(3))
        self._slot = table.cand * table.views + table.view
        self._hslot = table.hit_cand * table.views + table.hit_view
        for j in chosen:
            self.add(int(j))

    def gains(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, V) new drawn pixels, new drawn pixels on a line and new recalled line pixels of each candidate."""
        t, NV = self.t, (self.t.n, self.t.views)
        new = ~self.drawn[t.view, t.pix]
        nd = np.bincount(self._slot, weights=new, minlength=t.n * t.views).reshape(NV)
        ng = np.bincount(self._slot, weights=new & t.on_line, minlength=t.n * t.views).reshape(NV)
        nh = np.bincount(self._hslot, weights=~self.recalled[t.hit_view, t.hit_pix],
                         minlength=t.n * t.views).reshape(NV)
        return nd, ng, nh

    def f_with(self) -> np.ndarray:
        """(N,) line F of the set with each candidate added (a chosen one: the set's own F)."""
        nd, ng, nh = self.gains()
        return _f(*_per_view_scores(self.n_drawn + nd, self.good + ng, self.n_hit + nh, self.t.n_lines))

    def f(self) -> float:
        """Line F of the set (mean precision and recall over the views)."""
        return float(_f(*_per_view_scores(self.n_drawn, self.good, self.n_hit, self.t.n_lines)))

    def add(self, j: int) -> None:
        t = self.t
        a, b = np.searchsorted(t.cand, [j, j + 1])
        v, p = t.view[a:b], t.pix[a:b]
        new = ~self.drawn[v, p]
        self.n_drawn += np.bincount(v, weights=new, minlength=t.views)
        self.good += np.bincount(v, weights=new & t.on_line[a:b], minlength=t.views)
        self.drawn[v, p] = True
        ha, hb = np.searchsorted(t.hit_cand, [j, j + 1])
        hv, hp = t.hit_view[ha:hb], t.hit_pix[ha:hb]
        self.n_hit += np.bincount(hv, weights=~self.recalled[hv, hp], minlength=t.views)
        self.recalled[hv, hp] = True


def drawn_points(curves, points: np.ndarray, radius: float, samples: int = 256) -> list[np.ndarray]:
    """For each of the curves (N, 4, 3), the indices of the ``points`` (P, 3) within ``radius`` of its
    ``samples`` points (uniform t), as ``texture_recall`` counts them."""
    import torch
    from scipy.spatial import cKDTree

    from ..geometry.curves import evaluate

    if len(points) == 0 or len(curves) == 0:
        return [np.zeros(0, np.int64) for _ in range(len(curves))]
    tree = cKDTree(np.asarray(points, np.float64))
    out = []
    for c in evaluate(torch.as_tensor(np.asarray(curves), dtype=torch.float64), samples).numpy():
        hits = tree.query_ball_point(c, radius)
        out.append(np.unique(np.concatenate([np.asarray(h, np.int64) for h in hits])))
    return out


def add_texture_strokes(geo: InkTable, covers: list[np.ndarray], n_points: int, n_kept: int, *, max_new: int,
                        max_loss: float, allowed: np.ndarray | None = None) -> tuple[list[int], dict]:
    """The candidates added to the kept curves, in the order taken, and the record of each step.

    Args:
        geo: ink table of the N curves (the ``n_kept`` kept ones first, then the candidates) against the
            Freestyle lines of the training views.
        covers: N index arrays into ``n_points`` colour-edge points: the points each curve draws
            (:func:`drawn_points`).
        max_new: at most this many candidates are added.
        max_loss: the geometric line F of the kept curves plus the added ones stays at least the kept curves'
            own minus this.
        allowed: (N,) bool, the candidates that may be taken (default all).
    Returns:
        indices (into the N curves, all >= ``n_kept``) and ``{"f_geometry": [...], "drawn": [...], "stop": why}``
        with the geometric F and the share of the points drawn by the kept set first and after every step.
    """
    if len(covers) != geo.n:
        raise ValueError(f"{len(covers)} point sets for the {geo.n} curves of the ink table")
    ok = np.ones(geo.n, bool) if allowed is None else np.asarray(allowed, bool).copy()
    ok[:n_kept] = False
    g = SetCounts(geo, range(n_kept))
    got = np.zeros(max(int(n_points), 1), bool)
    for j in range(n_kept):
        got[covers[j]] = True
    f_geo0 = g.f()
    record = {"f_geometry": [round(f_geo0, 5)], "drawn": [round(float(got[:n_points].mean()), 5) if n_points else 0.0],
              "stop": "budget"}
    chosen: list[int] = []
    while len(chosen) < max_new:
        fg = g.f_with()
        gain = np.array([np.count_nonzero(~got[c]) for c in covers], float) / max(n_points, 1)
        useful = ok & (gain > 0)
        score = np.where(useful & (fg >= f_geo0 - max_loss), gain / np.maximum(g.f() - fg, MIN_LOSS), -np.inf)
        j = int(np.argmax(score))
        if score[j] == -np.inf:
            record["stop"] = "geometric line F" if useful.any() else "colour edges drawn"
            break
        chosen.append(j)
        ok[j] = False
        g.add(j)
        got[covers[j]] = True
        record["f_geometry"].append(round(g.f(), 5))
        record["drawn"].append(round(float(got[:n_points].mean()), 5))
    return chosen, record
