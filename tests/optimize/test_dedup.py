"""Curves that draw the same line twice are respawned where the respawn pool says (e.g. undrawn evidence)."""

from __future__ import annotations

import numpy as np
import torch

from pipeline.config import StageConfig
from pipeline.geometry.cameras import make_camera, project
from pipeline.geometry.curves import evaluate, random_walk_curves
from pipeline.losses.line import LineLoss
from pipeline.optimize.loop import StageInputs, optimize_stage
from pipeline.raster import rasterize_polylines


def _run(dedup: float, pool: np.ndarray | None):
    cams = [make_camera(15.0, 90.0 * i, res=64) for i in range(4)]
    g = torch.Generator().manual_seed(0)
    truth = random_walk_curves(torch.randn(2, 3, generator=g) * 0.3, 0.15, g)
    with torch.no_grad():
        targets = rasterize_polylines(project(evaluate(truth, 24), cams)[0], 64, 1.5)
    init = torch.cat([truth[:1], truth[:1] + 0.001, truth[1:]])   # curve 1 duplicates curve 0
    cfg = StageConfig(iterations=20, lr=1e-6, val_every=10, checkpoint_every=10, n_val_views=2,
                      samples_per_curve=24, w_adherence=0.0, respawn=True, dedup_dist=dedup)
    surf = np.random.default_rng(0).normal(size=(300, 3)) * 0.3
    inp = StageInputs(cams, LineLoss(targets, levels=3), init, surf, width=1.5, respawn_points=pool)
    return init, optimize_stage(inp, cfg, seed=0, show_bar=False)


def test_a_duplicate_is_respawned_from_the_pool_and_the_original_kept():
    pool = np.array([[0.9, 0.9, 0.9]])                         # the only place a respawn may start
    init, res = _run(0.02, pool)
    assert res.respawned >= 1
    c = res.curves
    assert torch.allclose(c[0], init[0], atol=1e-3)            # the first copy stays
    assert torch.allclose(c[1, 0], torch.tensor(pool[0], dtype=torch.float32), atol=1e-3)  # the copy moved
    assert torch.allclose(c[2], init[2], atol=1e-3)            # the distinct curve stays


def test_without_dedup_nothing_is_respawned():
    _, res = _run(0.0, None)
    assert res.respawned == 0
