"""The lifted outlines of key training views as curves: a stage's outline starts and pool candidates.

A view's visible contours (the ``freestyle_visible`` pass) are lifted to 3D with its depth map
(:mod:`pipeline.evidence.lift`), chained and fitted like the stable evidence
(:func:`pipeline.evidence.chains.evidence_curves`); silhouettes slide with the view, so no multi-view
stability holds them, but every key view contributes its own.
"""

from __future__ import annotations

import numpy as np
import torch

from ..geometry.curves import evaluate, lengths
from .chains import evidence_curves
from .lift import lift_lines
from .select import line_support, select_coverage

__all__ = ["outline_curves"]


def outline_curves(renders, n: int, n_views: int, seed: int, existing: torch.Tensor | None, *,
                   surface=None, cover_cap: float = 0.25, support_power: float = 0.0, fit_tol: float = 0.02,
                   max_turn_deg: float = 60.0, smooth: int = 0, min_length: float = 0.05) -> torch.Tensor:
    """Up to ``n`` curves fitted to the lifted visible contours of ``n_views`` key training views (evenly
    spaced azimuths, the elevation closest to the middle one), none drawn twice: longest first, or, given
    ``surface`` samples (P, 3), in the order of greedy coverage (:func:`pipeline.evidence.select.select_coverage`).
    With ``support_power`` p > 0 each candidate's weight is its line support across all training views
    (:func:`pipeline.evidence.select.line_support`) to the power p: outlines that many views draw come first.
    ``fit_tol``, ``max_turn_deg``, ``smooth`` and ``min_length`` go to
    :func:`pipeline.evidence.chains.evidence_curves` (a
    silhouette lifted with its view's depth zigzags in depth, which the 3D turn test reads as corners: a
    turn limit of 180 degrees leaves the splitting to the fit tolerance, and smoothing along the chain
    removes the zigzag before the fit)."""
    if n <= 0 or renders.freestyle_visible is None or renders.depth is None:
        return torch.zeros(0, 4, 3)
    cams = renders.cameras
    elevs = np.array([c.elev for c in cams])
    mid = elevs[np.argmin(np.abs(elevs - np.median(elevs)))]
    ring = [i for i, c in enumerate(cams) if c.elev == mid]
    azims = np.array([cams[i].azim % 360.0 for i in ring])
    picks = []
    for a in np.arange(n_views) * 360.0 / n_views:
        d = np.abs((azims - a + 180.0) % 360.0 - 180.0)
        picks.append(ring[int(np.argmin(d))])
    picks = sorted(set(picks))
    per_view = []
    for v in picks:
        pts, _, _ = lift_lines(renders.freestyle_visible[v : v + 1].numpy(), renders.depth[v : v + 1].numpy(),
                               [cams[v]], normals=False)
        ev = {"points": pts, "stability": np.ones(len(pts)), "kind": np.zeros(len(pts), dtype=np.int8)}
        per_view.append(evidence_curves(ev, n, seed=seed + v, min_weight=0.0, fit_tol=fit_tol,
                                        max_turn_deg=max_turn_deg, smooth=smooth, min_length=min_length))
    cands = torch.cat(per_view) if per_view else torch.zeros(0, 4, 3)
    drawn = evaluate(existing.double(), 32).reshape(-1, 3) if existing is not None and len(existing) else None
    samples = evaluate(cands.double(), 32)                                 # (N, 32, 3)
    weight = np.ones(len(cands))
    if support_power > 0 and len(cands) and renders.freestyle is not None:
        weight = line_support(samples.numpy(), cams, renders.freestyle[:, 0].numpy()) ** float(support_power)
    if surface is not None and len(cands):
        order = select_coverage(samples.numpy(), weight, surface, n,
                                placed=None if drawn is None else drawn.numpy(), cap=cover_cap, min_gain=1e-7)
    else:
        score = lengths(cands.double(), 32) * torch.as_tensor(weight)
        order = torch.argsort(score, descending=True).tolist()
    taken: list[torch.Tensor] = []
    for i in order:
        if len(taken) >= n:
            break
        s = samples[i]
        if drawn is not None and (torch.cdist(s, drawn).min(dim=1).values < 0.03).double().mean() > 0.5:
            continue
        taken.append(cands[i])
        drawn = s if drawn is None else torch.cat([drawn, s])
    return torch.stack(taken).float() if taken else torch.zeros(0, 4, 3)
