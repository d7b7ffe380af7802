import numpy as np
import torch

from pipeline.geometry.cameras import make_camera, project
from pipeline.geometry.curves import evaluate, lengths, random_walk_curves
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


def _bar_setup():
    """Three short curves piled on one end of a long bar of surface samples, seen by 4 cameras."""
    cams, targets, truth, _, _ = _setup()
    rng = np.random.default_rng(0)
    bar = np.c_[rng.uniform(-0.8, 0.8, 3000), rng.normal(0, 0.02, 3000), rng.normal(0, 0.02, 3000)]
    t = torch.linspace(0, 1, 4)[:, None]
    init = torch.stack([torch.tensor([-0.8, 0.02 * i, 0.0]) + t * torch.tensor([0.2, 0.0, 0.0]) for i in range(3)])
    return cams, targets, bar, init



def _bar_coverage(bar, curves):
    """Brute-force coverage (metrics.md) of the bar samples by the curves."""
    s = evaluate(curves.double(), 64).reshape(-1, 3).numpy()
    return float((((bar[:, None] - s[None]) ** 2).sum(-1).min(1)).mean())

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


def test_collapsed_curve_is_pruned():
    cams, targets, truth, init, pts = _setup()
    init = init.clone()
    init[1] = init[1, :1].expand(4, 3)      # a dot: length 0
    loss = LineLoss(targets, levels=4)
    cfg = _cfg(iterations=30, prune_patience=10, lr=1e-6)
    res = optimize_stage(StageInputs(cams, loss, init, pts, width=1.5), cfg, seed=0, show_bar=False)
    assert len(res.curves) == 2 and float(lengths(res.curves).min()) > 0.05
    kept = optimize_stage(StageInputs(cams, loss, init, pts, width=1.5), _cfg(iterations=30, prune_patience=40,
                          lr=1e-6), seed=0, show_bar=False)
    assert len(kept.curves) == 2  # not dead yet at the end: a dot shorter than prune_length is dropped anyway


def _mean_step(a: torch.Tensor, b: torch.Tensor) -> float:
    """Mean distance between corresponding samples of two curve sets."""
    return float((evaluate(a, 24) - evaluate(b, 24)).norm(dim=-1).mean())


def test_frozen_curves_are_drawn_and_never_move():
    cams, targets, truth, init, pts = _setup()
    frozen = truth[:2].clone().requires_grad_(True)    # even a leaf that asks for gradients
    kept = frozen.detach().clone()

    def run(frozen_curves, iterations):
        inp = StageInputs(cams, LineLoss(targets, levels=4), init[2:], pts, frozen=frozen_curves, width=1.5)
        return optimize_stage(inp, _cfg(iterations=iterations), seed=0, show_bar=False)

    # Drawn: two frozen curves on two of the three target lines take most of the loss away ...
    assert run(frozen, 0).best_val < 0.2 * run(None, 0).best_val
    # ... so the one new curve goes to the line they leave uncovered; alone, it stays torn between all three.
    with_frozen, alone = run(frozen, 120), run(None, 120)
    assert with_frozen.curves.shape == alone.curves.shape == (1, 4, 3)
    assert _mean_step(with_frozen.curves, truth[2:]) < 0.3 * _mean_step(init[2:], truth[2:])
    assert _mean_step(alone.curves, truth[2:]) > 0.8 * _mean_step(init[2:], truth[2:])
    # Never moved: not updated in place, no gradient, not returned among the stage's curves.
    assert torch.equal(frozen.detach(), kept) and frozen.grad is None
    assert not any(torch.allclose(c, f) for c in with_frozen.curves for f in kept)


def test_adherence_term_pulls_curves_onto_the_surface():
    """One view cannot tell depth: curves slid along the camera rays off a sphere draw exactly the target
    lines, so the image loss leaves them where they are; the adherence term (exact distance to the
    triangle mesh) brings them back onto the surface, still drawing the lines."""
    import trimesh

    from pipeline.geometry.distance import MeshDistance

    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.6)
    mesh = MeshDistance(np.asarray(sphere.vertices), np.asarray(sphere.faces))
    cams = [make_camera(15.0, 30.0, res=64)]
    eye = torch.as_tensor(cams[0].eye, dtype=torch.float32)
    g = torch.Generator().manual_seed(0)
    facing = torch.nn.functional.normalize(eye, dim=0) + 0.5 * torch.randn(3, 3, generator=g)
    seeds = torch.nn.functional.normalize(facing, dim=1) * 0.6                      # on the visible side
    truth = torch.nn.functional.normalize(random_walk_curves(seeds, 0.15, g), dim=-1) * 0.6
    with torch.no_grad():
        uv_truth, _ = project(evaluate(truth, 24), cams)
        targets = rasterize_polylines(uv_truth, 64, 1.5)
    init = eye + 0.8 * (truth - eye)                    # 20% of the way to the camera: same image
    with torch.no_grad():
        assert float((project(evaluate(init, 24), cams)[0] - uv_truth).abs().max()) < 1e-3

    def off_surface(curves):
        return float(mesh.distance(evaluate(curves.double(), 32).reshape(-1, 3).numpy()).mean())

    def run(w):
        inp = StageInputs(cams, LineLoss(targets, levels=4), init, np.asarray(sphere.vertices), mesh=mesh,
                          width=1.5)
        return optimize_stage(inp, _cfg(iterations=120, w_adherence=w, n_val_views=1), seed=0, show_bar=False)

    d0 = off_surface(init)
    assert d0 > 0.2
    on, off = run(1.0), run(0.0)
    assert off_surface(off.curves) > 0.9 * d0 and "adherence" not in off.history[-1]
    assert off_surface(on.curves) < 0.05 * d0
    assert on.history[-1]["adherence"] < 0.05 * on.history[0]["adherence"]     # the term itself fell
    with torch.no_grad():                                # ... and the curves still draw the target lines
        uv_on, _ = project(evaluate(on.curves, 24), cams)
    assert float((uv_on - uv_truth).norm(dim=-1).mean()) < 1.5


def test_coverage_term_spreads_curves_until_its_target():
    """Three curves piled on one end of a long bar of surface samples: with the coverage term they spread along
    the bar (coverage falls several-fold); with a target above the starting coverage nothing moves."""
    cams, targets, bar, init = _bar_setup()
    cov = lambda curves: _bar_coverage(bar, curves)

    def run(**kw):
        inp = StageInputs(cams, LineLoss(targets, levels=4, w_pyramid=0.0, w_chamfer=0.0), init, bar, width=1.5)
        return optimize_stage(inp, _cfg(iterations=150, lr=1e-2, w_ndc=0.0, **kw), seed=0, show_bar=False).curves

    c0 = cov(init)
    assert cov(run(w_coverage=100.0, cover_cap=2.0)) < 0.25 * c0
    held = run(w_coverage=100.0, cover_cap=2.0, coverage_target=2.0 * c0)
    assert torch.allclose(held, init, atol=1e-6)


def _ink(curves, cams, res=64, width=1.5):
    with torch.no_grad():
        uv, _ = project(evaluate(curves.float(), 24), cams)
        return rasterize_polylines(uv, res, width)[:, 0]


def test_guard_precision_matches_the_line_metric():
    """The guard's precision on the validation views equals metrics.md's line precision (scipy distance
    transforms in pipeline.evaluate.lines) of the same renders: 1 on the lines, lower when shifted off them."""
    from pipeline.evaluate.lines import line_precision_recall
    from pipeline.optimize.loop import _Stage

    cams, targets, truth, init, pts = _setup()
    lines = targets[:, 0] > 0.5
    for curves in (truth, truth + torch.tensor([0.08, 0.0, 0.0]), init):
        inp = StageInputs(cams, LineLoss(targets, levels=4), curves, pts, width=1.5, guard_lines=lines)
        st = _Stage(inp, _cfg(w_coverage=1.0, coverage_floor=0.5, coverage_floor_px=1.5), seed=0)
        ink = _ink(curves, cams)
        ref = np.mean([line_precision_recall(ink[v].numpy() > 0.5, lines[v].numpy(), 1.5)[0] for v in range(len(cams))])
        assert abs(st.guard_precision() - ref) < 1e-6
    assert _Stage(StageInputs(cams, LineLoss(targets, levels=4), truth, pts, width=1.5, guard_lines=lines),
                  _cfg(w_coverage=1.0, coverage_floor=0.5), seed=0).guard_precision() == 1.0


def test_precision_guard_spreads_curves_on_lines_and_holds_curves_off_them():
    """Coverage term with the guard: when every view draws a line along the whole bar the curves are on lines,
    the weight doubles up to its maximum and they spread along the bar; when no view draws a line there,
    precision is 0, the weight is 0 from the start and nothing moves."""
    cams, targets, bar, init = _bar_setup()
    whole = torch.tensor([[[-0.8, 0.0, 0.0], [-0.3, 0.0, 0.0], [0.3, 0.0, 0.0], [0.8, 0.0, 0.0]]])
    on = _ink(whole, cams, width=6.0) > 0.5

    cov = lambda curves: _bar_coverage(bar, curves)

    def run(lines, **kw):
        inp = StageInputs(cams, LineLoss(targets, levels=4, w_pyramid=0.0, w_chamfer=0.0), init, bar, width=1.5,
                          guard_lines=lines)
        cfg = _cfg(iterations=150, lr=1e-2, w_ndc=0.0, w_coverage=25.0, w_coverage_max=100.0, cover_cap=2.0,
                   coverage_floor=0.6, coverage_floor_px=3.0, **kw)
        return optimize_stage(inp, cfg, seed=0, show_bar=False)

    c0 = cov(init)
    spread = run(on)
    assert cov(spread.curves) < 0.25 * c0
    ws = [h["w_coverage"] for h in spread.history]
    assert ws[:3] == [50.0, 100.0, 100.0] and all(h["guard_precision"] >= 0.6 for h in spread.history[:3])
    assert spread.best_iter == 150   # every checkpoint meets the floor; the most spread one wins
    held = run(torch.zeros_like(on))
    assert torch.allclose(held.curves, init, atol=1e-6)
    assert all(h["w_coverage"] == 0.0 and h["guard_precision"] == 0.0 for h in held.history)


def test_guard_weight_steps_down_below_the_floor_and_resumes_exactly(tmp_path):
    """Curves that leave the lines while the coverage term pulls them: the guard's weight falls once
    precision drops below the floor; a run resumed from a checkpoint ends with the same curves and weights."""
    cams, targets, bar, init = _bar_setup()
    lines = _ink(init, cams, width=3.0) > 0.5   # lines only where the curves start: spreading leaves them
    loss = lambda: LineLoss(targets, levels=4, w_pyramid=0.0, w_chamfer=0.0)
    cfg = _cfg(iterations=200, lr=1e-2, w_ndc=0.0, w_coverage=25.0, w_coverage_max=200.0, cover_cap=2.0,
               coverage_floor=0.9, coverage_floor_px=2.0)
    full = optimize_stage(StageInputs(cams, loss(), init, bar, width=1.5, guard_lines=lines), cfg, seed=0,
                          show_bar=False)
    ws = [h["w_coverage"] for h in full.history]
    top = max(range(len(ws)), key=lambda i: ws[i])
    assert ws[top] > 25.0 and min(ws[top:]) < ws[top]          # rose while on the lines, then stepped down
    assert any(h["guard_precision"] < 0.9 for h in full.history)
    # the result is a checkpoint that met the floor, though later ones (off the lines) had lower coverage
    best = next(h for h in full.history if h["it"] == full.best_iter)
    assert best["guard_precision"] >= 0.9
    assert min(h["guard_coverage"] for h in full.history) < best["guard_coverage"]
    ck = tmp_path / "g.ckpt"
    optimize_stage(StageInputs(cams, loss(), init, bar, width=1.5, guard_lines=lines),
                   _cfg(**{**cfg.__dict__, "iterations": 120}), seed=0, checkpoint=ck, signature="s", show_bar=False)
    resumed = optimize_stage(StageInputs(cams, loss(), init, bar, width=1.5, guard_lines=lines), cfg, seed=0,
                             checkpoint=ck, signature="s", show_bar=False)
    assert resumed.resumed_from == 100
    assert torch.equal(resumed.curves, full.curves)
    assert [h["w_coverage"] for h in resumed.history] == ws


def test_coverage_spares_curves_on_lines():
    """coverage_spare_lines: of two curves at the two ends of the bar, the one every view draws as a line
    feels no coverage pull and stays exactly where it is, the other spreads; without it both move."""
    cams, targets, bar, _ = _bar_setup()
    t = torch.linspace(0, 1, 4)[:, None]
    init = torch.stack([torch.tensor([x, 0.0, 0.0]) + t * torch.tensor([0.2, 0.0, 0.0]) for x in (-0.8, 0.6)])
    lines = _ink(init[:1], cams, width=6.0) > 0.5

    def run(spare):
        inp = StageInputs(cams, LineLoss(targets, levels=4, w_pyramid=0.0, w_chamfer=0.0), init, bar, width=1.5,
                          guard_lines=lines)
        cfg = _cfg(iterations=100, lr=1e-2, w_ndc=0.0, w_coverage=50.0, cover_cap=2.0, coverage_floor=0.2,
                   coverage_floor_px=1.0, coverage_spare_lines=spare)
        return optimize_stage(inp, cfg, seed=0, show_bar=False).curves

    from pipeline.optimize.loop import _Stage
    st = _Stage(StageInputs(cams, LineLoss(targets, levels=4), init, bar, width=1.5, guard_lines=lines),
                _cfg(w_coverage=1.0, coverage_floor=0.2, coverage_floor_px=1.0, coverage_spare_lines=True), seed=0)
    sup = st.line_support()
    assert sup[0] == 1.0 and sup[1] < 0.5
    spared, plain = run(True), run(False)
    assert torch.equal(spared[0], init[0]) and (spared[1] - init[1]).abs().max() > 0.05
    assert (plain[0] - init[0]).abs().max() > 0.05
