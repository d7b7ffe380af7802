import numpy as np
import torch

from pipeline.geometry.curves import evaluate, lengths, random_walk_curves
from pipeline.geometry.cameras import make_camera, project
from pipeline.config import StageConfig
from pipeline.losses.line import LineLoss
from pipeline.optimize.loop import StageInputs, optimize_stage
from pipeline.optimize.schedule import view_schedule
from pipeline.raster import rasterize_polylines


def _setup(n_views=4, res=64, seed=0):
    cams = [make_camera(15.0, 90.0 * i, res=res) for i in range(n_views)]
    g = torch.Generator().manual_seed(seed)
    truth = random_walk_curves(torch.randn(3, 3, generator=g) * 0.3, 0.15, g)
    with torch.no_grad():
        uv, _ = project(evaluate(truth, 24), cams)
        targets = rasterize_polylines(uv, res, 1.5)
    init = truth + 0.05 * torch.randn(truth.shape, generator=g)
    pts = np.random.default_rng(0).normal(size=(500, 3)) * 0.3
    return cams, targets, truth, init, pts


def _cfg(**kw):
    base = dict(iterations=120, lr=3e-3, val_every=20, checkpoint_every=20, n_val_views=4, samples_per_curve=24,
                w_adherence=0.0, prune_patience=1000)
    base.update(kw)
    return StageConfig(**base)


def test_view_schedule_visits_each_view_once_per_epoch():
    seq = [view_schedule(i, 7, 1, seed=3)[0] for i in range(21)]
    for e in range(3):
        assert sorted(seq[7 * e : 7 * e + 7]) == list(range(7))
    assert seq[:7] != seq[7:14]
    assert view_schedule(5, 7, 2, seed=3) == [seq[10], seq[11]]


def test_optimisation_reduces_validation_loss():
    cams, targets, truth, init, pts = _setup()
    loss = LineLoss(targets, levels=4)
    res0 = optimize_stage(StageInputs(cams, loss, init, pts, width=1.5), _cfg(iterations=0), seed=0, show_bar=False)
    res = optimize_stage(StageInputs(cams, loss, init, pts, width=1.5), _cfg(), seed=0, show_bar=False)
    assert res.best_val < 0.8 * res0.best_val
    assert res.curves.shape == (3, 4, 3)
    assert res.history and res.history[-1]["it"] == 120


def test_resume_from_checkpoint_is_exact(tmp_path):
    cams, targets, truth, init, pts = _setup()
    loss = LineLoss(targets, levels=4)
    cfg = _cfg(iterations=80)
    full = optimize_stage(StageInputs(cams, loss, init, pts, width=1.5), cfg, seed=1, show_bar=False)
    ck = tmp_path / "stage.ckpt"
    # run 40 iterations with checkpoints, then "restart" with the full iteration count
    optimize_stage(StageInputs(cams, loss, init, pts, width=1.5), _cfg(iterations=40, checkpoint_every=20),
                   seed=1, checkpoint=ck, signature="s", show_bar=False)
    # the run above ends at 40 (no checkpoint at the last iteration); the last checkpoint is 20
    resumed = optimize_stage(StageInputs(cams, loss, init, pts, width=1.5), cfg, seed=1, checkpoint=ck,
                             signature="s", show_bar=False)
    assert resumed.resumed_from == 20
    assert torch.equal(resumed.curves, full.curves)
    # a different signature ignores the checkpoint
    other = optimize_stage(StageInputs(cams, loss, init, pts, width=1.5), cfg, seed=1, checkpoint=ck,
                           signature="other", show_bar=False)
    assert other.resumed_from == 0


def test_collapsed_curve_is_respawned_or_pruned():
    cams, targets, truth, init, pts = _setup()
    init = init.clone()
    init[1] = init[1, :1].expand(4, 3)      # a dot: length 0
    loss = LineLoss(targets, levels=4)
    cfg = _cfg(iterations=30, prune_patience=10, lr=1e-6, respawn=True)
    res = optimize_stage(StageInputs(cams, loss, init, pts, width=1.5), cfg, seed=0, show_bar=False)
    assert res.respawned >= 1
    assert len(res.curves) == 3
    assert float(lengths(res.curves).min()) > 0.05
    cfg = _cfg(iterations=30, prune_patience=10, lr=1e-6, respawn=False)
    res = optimize_stage(StageInputs(cams, loss, init, pts, width=1.5), cfg, seed=0, show_bar=False)
    assert len(res.curves) == 2 and res.respawned == 0


def test_frozen_curves_are_not_changed_and_are_drawn():
    cams, targets, truth, init, pts = _setup()
    loss = LineLoss(targets, levels=4)
    frozen = truth[:2].clone()
    res = optimize_stage(StageInputs(cams, loss, init[2:], pts, frozen=frozen, width=1.5), _cfg(iterations=40),
                         seed=0, show_bar=False)
    assert torch.equal(frozen, truth[:2])
    assert res.curves.shape == (1, 4, 3)
