"""The final choice of strokes under one budget: at most N strokes, each earning its place, geometric and texture
strokes competing by one criterion (numpy only, on ink tables, :mod:`pipeline.optimize.ink`).

The criterion is the training views' line F against the lines a viewer reads there: the Freestyle drawings united
with the salient texture lines (for a mesh without an appearance, the Freestyle drawings alone); the gain of a
stroke is the F of the set with it minus the F without it (``shared/notes/metrics.md``, "Stroke value", on the
training views). :func:`choose_strokes` is a local search from the geometric curves:

1. **prune** the stroke of the smallest gain while that gain is at most ``min_gain`` (a dash on a flat face, a
   second stroke on a line another draws: ink the set reads as well without) or the set holds more than the budget;
   where the prunes leave the set over its tangle bounds (below: its mean turning, its mean loop share in each group
   of views), a stroke leaves for good (**untangle**): the one of smallest gain whose leaving brings the set within
   the bound, or, where none does, the most tangled one (each untangle takes the fewest strokes);
2. **add**, while the set holds fewer than the budget, the candidate that raises F most (by more than
   ``min_gain``);
3. **swap** one of the ``swap_outs`` strokes of smallest gain for the candidate that raises F most;

until no step raises F by more than ``min_gain``. Every step but an untangle raises F and an untangled stroke does
not come back, so it ends; at the end every stroke's gain
is above ``min_gain`` and the set holds at most the budget. A guard keeps what the geometric strokes draw: no
candidate joins where it leaves their line F against the Freestyle lines more than ``max_loss`` below that of the
geometric curves, or, where the budget cannot hold them all, of the geometric strokes chosen alone at that budget
(texture strokes take the places of geometric ones only while the shape is still drawn; at a low level, where the
shape takes every stroke, none does).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .ink import InkTable
from .select import _f, _per_view_scores

__all__ = ["SetInk", "choose_strokes", "drawn_points"]


class SetInk:
    """Per-pixel multiplicities of a set of candidates in one :class:`InkTable` (how many chosen curves ink each
    pixel, how many recall each line pixel), so that the F of the set with any candidate added or any member
    removed follows from counts."""

    def __init__(self, table: InkTable, chosen: Sequence[int] = ()) -> None:
        t = self.t = table
        size = t.res * t.res
        self.cnt = np.zeros((t.views, size), np.int32)
        self.hcnt = np.zeros((t.views, size), np.int32)
        self._entries = np.searchsorted(t.cand, np.arange(t.n + 1))
        self._hits = np.searchsorted(t.hit_cand, np.arange(t.n + 1))
        self._slot = t.cand * t.views + t.view
        self._hslot = t.hit_cand * t.views + t.hit_view
        self.members: list[int] = []
        # per view: drawn pixels, drawn pixels on a line, recalled line pixels (kept up to date by add)
        self.drawn, self.good, self.recalled = (np.zeros(t.views) for _ in range(3))
        for j in chosen:
            self.add(int(j))

    def add(self, j: int, sign: int = 1) -> None:
        """Add candidate ``j`` to the set (``sign`` -1: remove it)."""
        t = self.t
        e = slice(self._entries[j], self._entries[j + 1])
        h = slice(self._hits[j], self._hits[j + 1])
        v, p, hv, hp = t.view[e], t.pix[e], t.hit_view[h], t.hit_pix[h]
        # a pixel changes state where the set inks it 0 times before an addition (once before a removal)
        flip = self.cnt[v, p] == (0 if sign > 0 else 1)
        hflip = self.hcnt[hv, hp] == (0 if sign > 0 else 1)
        self.drawn += sign * np.bincount(v[flip], minlength=t.views)
        self.good += sign * np.bincount(v[flip], weights=t.on_line[e][flip], minlength=t.views)
        self.recalled += sign * np.bincount(hv[hflip], minlength=t.views)
        self.cnt[v, p] += sign      # a candidate inks a pixel of a view once: no repeated index
        self.hcnt[hv, hp] += sign
        if sign > 0:
            self.members.append(j)
        else:
            self.members.remove(j)

    def _counts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.drawn, self.good, self.recalled

    def f(self) -> float:
        """Line F of the set (mean precision and recall over the views, metrics.md)."""
        return float(_f(*_per_view_scores(*self._counts(), self.t.n_lines)))

    def f_added(self) -> np.ndarray:
        """(N,) line F of the set with each candidate added (a member: the set's own F)."""
        t = self.t
        shape = (t.n, t.views)
        new = self.cnt[t.view, t.pix] == 0
        nd = np.bincount(self._slot, weights=new, minlength=t.n * t.views).reshape(shape)
        ng = np.bincount(self._slot, weights=new & t.on_line, minlength=t.n * t.views).reshape(shape)
        nh = np.bincount(self._hslot, weights=self.hcnt[t.hit_view, t.hit_pix] == 0,
                         minlength=t.n * t.views).reshape(shape)
        d, g, h = self._counts()
        return _f(*_per_view_scores(d + nd, g + ng, h + nh, t.n_lines))

    def f_removed(self) -> np.ndarray:
        """(len(members),) line F of the set without each member (in ``members`` order)."""
        t = self.t
        d, g, h = self._counts()
        out = np.empty(len(self.members))
        for k, j in enumerate(self.members):
            e = slice(self._entries[j], self._entries[j + 1])
            hh = slice(self._hits[j], self._hits[j + 1])
            lone = self.cnt[t.view[e], t.pix[e]] == 1              # pixels only this member inks
            ld = np.bincount(t.view[e][lone], minlength=t.views)
            lg = np.bincount(t.view[e][lone], weights=t.on_line[e][lone], minlength=t.views)
            hl = self.hcnt[t.hit_view[hh], t.hit_pix[hh]] == 1     # line pixels only this member recalls
            lh = np.bincount(t.hit_view[hh][hl], minlength=t.views)
            out[k] = float(_f(*_per_view_scores(d - ld, g - lg, h - lh, t.n_lines)))
        return out


def choose_strokes(union: InkTable, geometry: InkTable, n_geometric: int, budget: int, *, max_loss: float,
                   min_gain: float = 0.0, allowed: np.ndarray | None = None, turning: np.ndarray | None = None,
                   max_turning: float = np.inf, loops: np.ndarray | None = None, max_loops: float = np.inf,
                   start: Sequence[int] | None = None, swap_outs: int = 6, max_steps: int = 1000
                   ) -> tuple[list[int], dict]:
    """The strokes kept (module docstring): indices into ``union``'s candidates, ascending.

    Args:
        union: ink table of the N candidates (the ``n_geometric`` geometric curves first, then the texture
            candidates) against the lines of the criterion (Freestyle united with the texture lines).
        geometry: ink table of the ``n_geometric`` geometric curves alone against the Freestyle lines (the guard).
        budget: the most strokes kept.
        max_loss: a candidate joins only where the geometric strokes kept then draw the Freestyle lines with F at
            least that of the allowed geometric curves (where more of them than ``budget``: of the geometric strokes
            chosen alone at this budget) minus this, or a geometric curve joins that draws more of the shape.
        min_gain: a stroke is kept only where its gain (F with it minus F without it) is above this.
        allowed: (N,) bool, the candidates that may be kept (default all); the allowed geometric curves start in
            the set, and the guard and the bounds are those of the allowed geometric curves.
        turning: (N,) each candidate's mean turning in the views (radians, :func:`pipeline.optimize.select.curve_tangle`):
            an addition or a swap keeps the set's mean turning at most ``max_turning`` or the geometric curves' own,
            whichever is more (the final choice's tangle bound, as in :func:`pipeline.optimize.select.choose`).
        loops: (N,) or (N, R) each candidate's share of the views in which it crosses itself, in each of R groups
            of views (the rings of a view band: a viewer orbiting at one elevation); the set's mean in every group
            stays at most ``max_loops`` or the geometric curves' own there, whichever is more (at a low level one
            looping stroke is a large share of the strokes, and its loops gather at some elevations).
        start: the geometric curves the set starts from (default all; the others, e.g. trimmed copies of looping
            ones, are geometric candidates: they count in the guard's table).
        swap_outs: a swap takes out one of this many members of smallest gain.
    Returns:
        the kept indices and a record: ``f`` (criterion) and ``f_geometry`` (guard) before and after, the steps
        (``["remove", j]``, ``["untangle", j]``, ``["add", j]``, ``["swap", out, in]``), the gains of the kept
        strokes, ``stop``.
    """
    if geometry.n != n_geometric or union.n < n_geometric:
        raise ValueError(f"tables of {union.n} and {geometry.n} candidates for {n_geometric} geometric curves")
    ok = np.ones(union.n, bool) if allowed is None else np.asarray(allowed, bool).copy()
    turn = np.zeros(union.n) if turning is None else np.asarray(turning, np.float64)
    first = range(n_geometric) if start is None else [int(j) for j in start]
    start = [j for j in first if ok[j]]
    loop = np.zeros((union.n, 1)) if loops is None else np.asarray(loops, np.float64).reshape(union.n, -1)
    tangle_of = np.vstack([turn[None], loop.T])   # (1 + R, N): turning, loops per group, each bounded on the mean
    limits = [float(max_turning)] + [float(max_loops)] * loop.shape[1]
    caps = np.maximum(limits, tangle_of[:, start].mean(axis=1) if start else 0.0)
    u = SetInk(union, start)
    g = SetInk(geometry, start)
    f_geo0, f0 = g.f(), u.f()
    f_ref = -np.inf                         # no texture candidate: nothing to guard
    if union.n > n_geometric and len(start) <= budget:  # the guard's reference: the geometric curves as they are
        f_ref = f_geo0
    elif union.n > n_geometric:             # or, where the budget cannot hold them, the best of them it holds
        _, alone = choose_strokes(geometry, geometry, n_geometric, budget, max_loss=np.inf, min_gain=min_gain,
                                  allowed=ok[:n_geometric], turning=turn[:n_geometric], max_turning=max_turning,
                                  loops=loop[:n_geometric], max_loops=max_loops, start=first, swap_outs=swap_outs,
                                  max_steps=max_steps)
        f_ref = alone["f"][-1]
    steps: list[list[int]] = []

    def geo_after_add() -> np.ndarray:
        out = np.full(union.n, g.f())
        out[:n_geometric] = g.f_added()
        return out

    def toggle(j: int, sign: int) -> None:
        u.add(j, sign)
        if j < n_geometric:
            g.add(j, sign)

    def best_in(fu: float, size: int) -> tuple[float, int]:
        """The best candidate to join the members (``size`` members after it joins) and its gain."""
        tangle = ((tangle_of[:, u.members].sum(axis=1)[:, None] + tangle_of) / size <= caps[:, None]).all(axis=0)
        after = geo_after_add()             # within the guard, or drawing more of the shape than before
        guard = (after >= f_ref - max_loss) | (after > g.f() + 1e-12)
        score = np.where(ok & tangle & guard, u.f_added() - fu, -np.inf)
        score[u.members] = -np.inf
        j = int(np.argmax(score))
        return float(score[j]), j

    stop = "no better step"
    for _ in range(int(max_steps)):
        fu = u.f()
        gains = fu - u.f_removed()
        k = int(np.argmin(gains)) if len(gains) else -1
        if k >= 0 and (gains[k] <= min_gain or len(u.members) > budget):
            j = u.members[k]
            toggle(j, -1)
            steps.append(["remove", j])
            continue
        means = tangle_of[:, u.members].mean(axis=1) if u.members else caps
        over = np.flatnonzero(means > caps + 1e-12)
        if len(over):                       # the prunes left the set over a tangle bound (straight idle strokes went)
            a, cap = tangle_of[over[0], u.members], caps[over[0]]
            n = len(a)                        # the set's mean without each member: which leaving ends it
            within = np.flatnonzero((a.sum() - a) / max(n - 1, 1) <= cap + 1e-12)
            # the one of smallest gain whose leaving brings the set within the bound, else the most tangled one
            q = int(min(within, key=lambda i: gains[i])) if len(within) else int(np.lexsort((gains, -a))[0])
            j = u.members[q]
            toggle(j, -1)
            ok[j] = False                     # it does not come back: every later step raises F
            steps.append(["untangle", j])
            continue
        if len(u.members) < budget:
            gain, j = best_in(fu, len(u.members) + 1)
            if gain > min_gain:
                toggle(j, 1)
                steps.append(["add", j])
                continue
        best, members = (min_gain, -1, -1), list(u.members)
        for k in np.argsort(gains, kind="stable")[: int(swap_outs)]:
            out = members[int(k)]
            toggle(out, -1)
            gain, j = best_in(fu, len(u.members) + 1)
            if j != out and gain > best[0]:
                best = (gain, out, j)
            toggle(out, 1)
        if best[1] < 0:
            break
        toggle(best[1], -1)
        toggle(best[2], 1)
        steps.append(["swap", best[1], best[2]])
    else:
        stop = "step limit"
    kept = sorted(u.members)
    gains = dict(zip(u.members, u.f() - u.f_removed()))
    record = {"f": [round(f0, 5), round(u.f(), 5)], "f_geometry": [round(f_geo0, 5), round(g.f(), 5)],
              "f_geometry_reference": None if f_ref == -np.inf else round(float(f_ref), 5),
              "steps": steps, "gains": [round(float(gains[j]), 5) for j in kept], "stop": stop}
    return kept, record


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
