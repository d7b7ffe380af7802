"""The naive-contours baseline: every aggregated contour point is drawn, whatever its stability."""

from __future__ import annotations

import numpy as np
import torch

from pipeline.evidence.naive import contour_curves
from pipeline.geometry.curves import evaluate


def test_every_contour_point_is_drawn_and_texture_is_not():
    x = np.linspace(0, 1, 201)
    line = np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1)
    arc = np.stack([np.cos(x * np.pi), np.sin(x * np.pi) + 2.0, np.zeros_like(x)], 1)
    tex = line + [0, 5, 0]
    ev = {"points": np.concatenate([line, arc, tex]), "kind": np.r_[np.zeros(402), np.ones(201)],
          "stability": np.r_[np.zeros(201), np.ones(201), np.ones(201)]}      # unstable points count too
    curves, n = contour_curves(ev, fit_tol=0.01)
    assert n == 402
    samples = evaluate(curves.double(), 200).reshape(-1, 3).numpy()
    d = np.linalg.norm(ev["points"][:, None] - samples[None], axis=2).min(1)
    assert d[:402].max() < 0.02          # every contour point lies on a curve
    assert d[402:].min() > 1.0           # texture points are not contours
    assert torch.isfinite(curves).all()
