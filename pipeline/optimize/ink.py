"""Ink tables: every candidate curve rasterised once, alone, into sparse per-view pixel lists, with the line pixels it
lies on and recalls (the final choice's and the polish's scores are sums over such tables, :mod:`.select`).

A table's rows are candidate-major, so the tables of consecutive groups of candidates join into the table of all of
them (:func:`concat_tables`) and a group is cut out of one (:func:`table_part`): the candidate pool draws its
candidates beside stage II, the final choice only the optimised curves.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from ..checks import check_shape

__all__ = ["InkTable", "stroke_footprints", "ink_table", "concat_tables", "table_part", "table_subset"]


@dataclass(frozen=True)
class InkTable:
    """Sparse ink of N candidates in V views of side ``res``.

    ``cand``, ``view``, ``pix`` (M,): one entry per (candidate, view, ink pixel), ``pix`` a flat index
    ``row * res + col``; ``on_line`` (M,) whether that pixel lies within the tolerance of a line.
    ``hit_cand``, ``hit_view``, ``hit_pix`` (H,): the line pixels within the tolerance of each
    candidate's ink (what it recalls). ``n_lines`` (V,): line pixels per view.
    """

    cand: np.ndarray
    view: np.ndarray
    pix: np.ndarray
    on_line: np.ndarray
    hit_cand: np.ndarray
    hit_view: np.ndarray
    hit_pix: np.ndarray
    n_lines: np.ndarray
    n: int
    views: int
    res: int


def _disk(radius: float) -> list[tuple[int, int]]:
    r = int(np.floor(radius))
    return [(dy, dx) for dy in range(-r, r + 1) for dx in range(-r, r + 1) if dy * dy + dx * dx <= radius * radius]


def stroke_footprints(curves: torch.Tensor, cameras: Sequence, *, width: float, samples: int = 64, chunk: int = 16
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Each curve (N, 4, 3) rasterised alone into every view (the run's rasteriser, :mod:`pipeline.raster`): one
    entry per (curve, view, pixel) it covers, ``(cand, view, pix, value)`` (M,) with ``pix`` the flat index
    ``row * res + col`` and ``value`` its coverage in (0, 1]; the rasteriser composes curves by union, so the ink of a
    set is ``1 - prod (1 - value)`` over its curves. Each curve is drawn in a window around its stroke (shifted by
    whole pixels), not on a whole view."""
    from ..geometry.cameras import project
    from ..geometry.curves import evaluate
    from ..raster import rasterize_polylines

    V, res = len(cameras), int(cameras[0].res)
    t = torch.linspace(0.0, 1.0, samples, dtype=torch.float32)
    cand, view, pix, val = [], [], [], []
    pad = float(np.ceil(width)) + 2.0   # the ink of a stroke lies within width / 2 + 1 px of its polyline
    with torch.no_grad():
        for i in range(0, len(curves), chunk):
            uv, _ = project(evaluate(curves[i : i + chunk].float(), t), cameras)     # (V, k, S, 2)
            k = uv.shape[1]
            # every (candidate, view) pair is its own canvas: one call draws the chunk's candidates apart
            uv = uv.transpose(0, 1).reshape(k * V, samples, 2)
            lo = torch.floor(uv.amin(dim=1) - pad).clamp(0.0, float(res))       # (kV, 2) window corner (x, y)
            hi = torch.ceil(uv.amax(dim=1) + pad).clamp(0.0, float(res))
            side = int(min(res, max(1.0, float((hi - lo).amax()))))
            cover = rasterize_polylines((uv - lo[:, None]).reshape(k * V, 1, samples, 2), side, width)[:, 0].numpy()
            c, r, q = np.nonzero(cover > 0)
            lo_np = lo.numpy().astype(np.int64)
            row, col = r + lo_np[c, 1], q + lo_np[c, 0]
            inside = (row < res) & (col < res)
            val.append(cover[c, r, q][inside].astype(np.float64))
            c = c[inside]
            cand.append((i + c // V).astype(np.int64))
            view.append((c % V).astype(np.int64))
            pix.append((row[inside] * res + col[inside]).astype(np.int64))
    cat = [np.concatenate(x) if x else np.zeros(0, np.int64) for x in (cand, view, pix)]
    return cat[0], cat[1], cat[2], np.concatenate(val) if val else np.zeros(0)


def ink_table(curves: torch.Tensor, cameras: Sequence, lines: np.ndarray, *, width: float, tol_px: float,
              samples: int = 64, chunk: int = 16, footprints: tuple | None = None) -> InkTable:
    """Rasterise each candidate alone into every view (the run's rasteriser and stroke width).

    Args:
        curves: (N, 4, 3) candidate control points (normalised frame).
        cameras: V cameras of one resolution R.
        lines: (V, R, R) line ink in [0, 1] (> 0.5 is a line), e.g. the training views' Freestyle renders.
        width: stroke width in pixels at R; ``tol_px`` the precision / recall tolerance in pixels at R.
        samples: points per curve for the polylines; ``chunk`` candidates are drawn per rasteriser call.
        footprints: the curves' :func:`stroke_footprints` at these settings, made before (the same table for
            several line sets from one rasterisation).
    """
    from ..evidence.select import line_neighbourhoods

    check_shape(curves, ["N", "4", "3"], "curves")
    V, res = len(cameras), int(cameras[0].res)
    check_shape(lines, [str(V), str(res), str(res)], "lines")
    target = np.asarray(lines) > 0.5
    near = line_neighbourhoods(target, tol_px).reshape(V, -1)
    flat_target = target.reshape(V, -1)
    cand_a, view_a, pix_a, value = footprints if footprints is not None else \
        stroke_footprints(curves, cameras, width=width, samples=samples, chunk=chunk)
    ink = value > 0.5
    cand_a, view_a, pix_a = cand_a[ink], view_a[ink], pix_a[ink]
    rows, cols = pix_a // res, pix_a % res
    keys = []
    for dy, dx in _disk(tol_px):
        r, c = rows + dy, cols + dx
        ok = (r >= 0) & (r < res) & (c >= 0) & (c < res)
        q = r[ok] * res + c[ok]
        hit = flat_target[view_a[ok], q]
        keys.append((cand_a[ok][hit] * V + view_a[ok][hit]) * res * res + q[hit])
    k = np.unique(np.concatenate(keys)) if keys else np.zeros(0, np.int64)
    per = V * res * res
    return InkTable(cand=cand_a, view=view_a, pix=pix_a, on_line=near[view_a, pix_a],
                    hit_cand=k // per, hit_view=(k % per) // (res * res), hit_pix=k % (res * res),
                    n_lines=flat_target.sum(1).astype(np.float64), n=len(curves), views=V, res=res)


_TABLE_ENTRIES = ("cand", "view", "pix", "on_line")
_TABLE_HITS = ("hit_cand", "hit_view", "hit_pix")


def concat_tables(tables: Sequence[InkTable]) -> InkTable:
    """One table of the candidates of ``tables`` in order (the second's first candidate follows the first's last):
    the table :func:`ink_table` makes of the concatenated candidates (its rows are candidate-major)."""
    if not tables:
        raise ValueError("need at least one table")
    t0 = tables[0]
    if any(t.views != t0.views or t.res != t0.res or not np.array_equal(t.n_lines, t0.n_lines) for t in tables):
        raise ValueError("tables of different views or lines")
    offsets = np.cumsum([0] + [t.n for t in tables[:-1]])
    cat = {f: np.concatenate([getattr(t, f) + o if f in ("cand", "hit_cand") else getattr(t, f)
                              for t, o in zip(tables, offsets)]) for f in _TABLE_ENTRIES + _TABLE_HITS}
    return InkTable(**cat, n_lines=t0.n_lines, n=int(sum(t.n for t in tables)), views=t0.views, res=t0.res)


def table_part(table: InkTable, lo: int, hi: int) -> InkTable:
    """The table of candidates ``lo`` to ``hi - 1`` alone (renumbered from 0)."""
    a, b = np.searchsorted(table.cand, [lo, hi])
    ha, hb = np.searchsorted(table.hit_cand, [lo, hi])
    part = {f: getattr(table, f)[a:b] for f in _TABLE_ENTRIES} | {f: getattr(table, f)[ha:hb] for f in _TABLE_HITS}
    part["cand"], part["hit_cand"] = part["cand"] - lo, part["hit_cand"] - lo
    return InkTable(**part, n_lines=table.n_lines, n=int(hi - lo), views=table.views, res=table.res)


def table_subset(table: InkTable, keep: np.ndarray) -> InkTable:
    """The table of the candidates ``keep`` (increasing indices) alone, renumbered 0 .. len(keep) - 1 in that order."""
    keep = np.asarray(keep, dtype=np.int64)
    new = np.full(table.n, -1, dtype=np.int64)
    new[keep] = np.arange(len(keep))
    e, h = new[table.cand] >= 0, new[table.hit_cand] >= 0
    part = {f: getattr(table, f)[e] for f in _TABLE_ENTRIES} | {f: getattr(table, f)[h] for f in _TABLE_HITS}
    part["cand"], part["hit_cand"] = new[part["cand"]], new[part["hit_cand"]]
    return InkTable(**part, n_lines=table.n_lines, n=int(len(keep)), views=table.views, res=table.res)
