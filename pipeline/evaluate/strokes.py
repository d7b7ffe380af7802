"""Stroke value (``shared/notes/metrics.md``, "Stroke value", binding): what each stroke adds to the drawing.

The F of a set of strokes is the line F of metrics.md (mean precision and recall over the views at 4 px, a view
where exactly one of the curve ink and the target is empty scoring 0) against the target lines (the novel views'
Freestyle lines, united with their texture lines on a mesh with an appearance), with the curve ink rendered at
the metric's width; the gain of a stroke is F(all) - F(all but this one). ``idle_strokes`` is the share of
strokes whose gain is <= 0, ``stroke_gain_min`` / ``stroke_gain_median`` the smallest and the median gain.

Exact without N + 1 renders: each stroke is rasterised alone (:func:`pipeline.optimize.ink.stroke_footprints`,
the rasteriser of :func:`pipeline.render.curves.render_curves`), and as the rasteriser composes strokes by union
(ink = 1 - prod (1 - coverage)), the ink of the set without one stroke differs only inside that stroke's
footprint, where it follows from the sum of log(1 - coverage) of the others. Precision then needs the distance
transform of the target once per view; recall the number of ink pixels within 4 px of each target pixel, less
those of the pixels the stroke alone inks.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = ["stroke_gains", "stroke_value_metrics", "TOL_PX"]

TOL_PX = 4.0
_LOG_FLOOR = np.log(1e-9)  # log(1 - coverage) of a fully covered pixel (the rasteriser's 1 - 2e-9)


def _disk(radius: float) -> np.ndarray:
    r = int(np.floor(radius))
    d = np.array([(dy, dx) for dy in range(-r, r + 1) for dx in range(-r, r + 1) if dy * dy + dx * dx <= radius ** 2])
    return d.reshape(-1, 2)


def _f(p: float, r: float) -> float:
    return 2.0 * p * r / (p + r) if p + r > 0 else 0.0


def stroke_gains(curves: torch.Tensor, cameras, lines: np.ndarray, *, width_at_512: float = 3.0,
                 tol_px: float = TOL_PX) -> tuple[np.ndarray, float]:
    """(N,) the gain of each of the curves (N, 4, 3) and the F of all of them, against ``lines`` (V, R, R) bool
    in the ``cameras`` (one resolution R), the curve ink drawn as :func:`pipeline.render.curves.render_curves`
    draws it (``width_at_512``) and thresholded at 0.5."""
    from scipy.ndimage import correlate, distance_transform_edt

    from ..optimize.ink import stroke_footprints
    from ..raster import recommended_samples, stroke_width_px

    V, res = len(cameras), int(cameras[0].res)
    lines = np.asarray(lines, bool)
    if lines.shape != (V, res, res):
        raise ValueError(f"lines must be ({V}, {res}, {res}), got {lines.shape}")
    n = len(curves)
    if n == 0:
        return np.zeros(0), 0.0
    cand, view, pix, val = stroke_footprints(curves.float(), cameras, width=stroke_width_px(res, width_at_512),
                                             samples=recommended_samples(res), chunk=8)
    size = res * res
    logs = np.log(np.maximum(1.0 - val, np.exp(_LOG_FLOOR)))
    total = np.zeros(V * size)
    np.add.at(total, view * size + pix, logs)
    thr = np.log(0.5)
    ink = (total < thr).reshape(V, size)                                   # 1 - exp(total) > 0.5
    flat_lines = lines.reshape(V, size)
    near_line = np.stack([distance_transform_edt(~l) <= tol_px for l in lines]).reshape(V, size)
    disk = _disk(tol_px)
    # per view: how many ink pixels lie within tol of each pixel
    r = int(np.floor(tol_px))
    kernel = np.zeros((2 * r + 1, 2 * r + 1), np.int32)
    kernel[disk[:, 0] + r, disk[:, 1] + r] = 1
    counts = np.stack([correlate(i.reshape(res, res).astype(np.int32), kernel, mode="constant") for i in ink])
    counts = counts.reshape(V, size)
    n_lines = flat_lines.sum(1)
    d_all, g_all = ink.sum(1), (ink & near_line).sum(1)
    h_all = (flat_lines & (counts > 0)).sum(1)

    def score(d, g, h) -> float:
        p = np.where(d > 0, g / np.maximum(d, 1), n_lines == 0)
        r = np.where(n_lines > 0, h / np.maximum(n_lines, 1), d == 0)
        return _f(float(p.mean()), float(r.mean()))

    f_all = score(d_all, g_all, h_all)
    order = np.argsort(cand, kind="stable")
    bounds = np.searchsorted(cand[order], np.arange(n + 1))
    gains = np.zeros(n)
    for s in range(n):
        e = order[bounds[s]:bounds[s + 1]]
        key = view[e] * size + pix[e]
        left = total[key] - logs[e]                                        # the others' log(1 - coverage)
        lost = ink.reshape(-1)[key] & ~(left < thr)                        # inked with the stroke, not without
        v_l, p_l = view[e][lost], pix[e][lost]
        d = d_all - np.bincount(v_l, minlength=V)
        g = g_all - np.bincount(v_l, weights=near_line[v_l, p_l], minlength=V)
        # target pixels that lose an ink pixel within tol, and whether any is left
        rr, cc = np.divmod(p_l, res)
        hit_v, hit_p = [], []
        for dy, dx in disk:
            r2, c2 = rr + dy, cc + dx
            ok = (r2 >= 0) & (r2 < res) & (c2 >= 0) & (c2 < res)
            hit_v.append(v_l[ok])
            hit_p.append(r2[ok] * res + c2[ok])
        hv, hp = np.concatenate(hit_v), np.concatenate(hit_p)
        on = flat_lines[hv, hp]
        hv, hp = hv[on], hp[on]
        k = hv * size + hp
        uniq, dec = np.unique(k, return_counts=True)
        gone = counts.reshape(-1)[uniq] - dec <= 0
        h = h_all - np.bincount(uniq[gone] // size, minlength=V)
        gains[s] = f_all - score(d, g, h)
    return gains, f_all


def stroke_value_metrics(curves: torch.Tensor, cameras, lines: np.ndarray, width_at_512: float = 3.0) -> dict:
    """``idle_strokes``, ``stroke_gain_min``, ``stroke_gain_median`` (and ``stroke_f``, the F of all strokes) of
    metrics.md "Stroke value"; None without strokes."""
    gains, f = stroke_gains(curves, cameras, lines, width_at_512=width_at_512)
    if not len(gains):
        return {"idle_strokes": None, "stroke_gain_min": None, "stroke_gain_median": None, "stroke_f": None}
    return {"idle_strokes": float(np.mean(gains <= 0)), "stroke_gain_min": float(gains.min()),
            "stroke_gain_median": float(np.median(gains)), "stroke_f": float(f)}
