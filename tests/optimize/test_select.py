"""Choosing the final curves from an over-complete pool (pipeline/optimize/select.py): its scores equal the binding line metrics on the
same renders, and greedy selection prefers strokes on lines, or spread strokes when coverage weighs."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from pipeline.optimize.select import (choose, coverage_candidates, curve_turning, greedy_select, ink_table, set_scores,
                                      surface_distances)
from pipeline.evaluate.lines import line_scores
from pipeline.geometry.cameras import make_camera, project
from pipeline.geometry.curves import evaluate
from pipeline.raster import rasterize_polylines, stroke_width_px

RES = 64


def _segment(a, b) -> list[list[float]]:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return [list(a + (b - a) * k / 3.0) for k in range(4)]


def _renders(curves: torch.Tensor, cams) -> np.ndarray:
    """(V, R, R) bool ink of each candidate alone, OR-ed: the independent union."""
    t = torch.linspace(0, 1, 64)
    ink = np.zeros((len(cams), RES, RES), bool)
    for c in curves:
        uv, _ = project(evaluate(c[None].float(), t), cams)
        ink |= (rasterize_polylines(uv, RES, stroke_width_px(RES))[:, 0] > 0.5).numpy()
    return ink


@pytest.fixture(scope="module")
def scene():
    """Three views; the lines are the render of a square's four edges in the y = 0.3 plane; the candidates
    are those edges (on lines), two diagonals across the square (off them) and one edge shifted by 0.05."""
    cams = [make_camera(20.0, a, res=RES) for a in (10.0, 100.0, 200.0)]
    s = 0.5
    corners = [(-s, 0.3, -s), (s, 0.3, -s), (s, 0.3, s), (-s, 0.3, s)]
    edges = [_segment(corners[i], corners[(i + 1) % 4]) for i in range(4)]
    diags = [_segment(corners[0], corners[2]), _segment(corners[1], corners[3])]
    shifted = [_segment((-s, 0.35, -s), (s, 0.35, -s))]
    cand = torch.tensor(edges + diags + shifted, dtype=torch.float32)
    lines = _renders(cand[:4], cams).astype(np.float32)
    table = ink_table(cand, cams, lines, width=stroke_width_px(RES), tol_px=1.5)
    gx, gz = np.meshgrid(np.linspace(-s, s, 9), np.linspace(-s, s, 9))
    surface = np.stack([gx.ravel(), np.full(gx.size, 0.3), gz.ravel()], 1)
    return cams, cand, lines, table, surface_distances(cand, surface)


def test_set_scores_equal_the_line_metric_on_the_union(scene):
    cams, cand, lines, table, _ = scene
    for chosen in ([0], [4], [0, 1, 4], [2, 5, 6], list(range(7))):
        union = _renders(cand[chosen], cams).astype(np.float32)
        want = line_scores(list(union), list(lines), taus=(1.5,))
        got = set_scores(table, None, chosen)
        assert got["precision"] == pytest.approx(want["line_precision_1.5px"], abs=1e-12)
        assert got["recall"] == pytest.approx(want["line_recall_1.5px"], abs=1e-12)
        assert got["f"] == pytest.approx(want["line_f_1.5px"], abs=1e-12)
    assert set_scores(table, None, [0, 1, 2, 3])["f"] == pytest.approx(1.0)
    assert set_scores(table, None, [4])["precision"] < 0.5


def test_coverage_is_the_nearest_squared_distance(scene):
    _, cand, _, table, d2 = scene
    s = 0.5
    gx, gz = np.meshgrid(np.linspace(-s, s, 9), np.linspace(-s, s, 9))
    surface = np.stack([gx.ravel(), np.full(gx.size, 0.3), gz.ravel()], 1)
    pts = evaluate(cand[[0, 4]].double(), 64).reshape(-1, 3).numpy()
    brute = ((surface[:, None] - pts[None]) ** 2).sum(-1).min(1).mean()
    assert set_scores(table, d2, [0, 4])["coverage"] == pytest.approx(brute, rel=1e-9)


def test_greedy_takes_the_best_set_first(scene):
    _, _, _, table, d2 = scene
    # the first pick is the single candidate of highest F, the first pair the best pair given it
    f1 = [set_scores(table, None, [i])["f"] for i in range(table.n)]
    chosen = greedy_select(table, None, 4)
    assert chosen[0] == int(np.argmax(f1))
    f2 = {j: set_scores(table, None, [chosen[0], j])["f"] for j in range(table.n) if j != chosen[0]}
    assert chosen[1] == max(f2, key=lambda j: (f2[j], -j))
    # without coverage, four picks are the four edges (the exact lines); brute force agrees it is the best set
    assert sorted(chosen) == [0, 1, 2, 3]
    best = max(itertools.combinations(range(table.n), 4), key=lambda c: set_scores(table, None, c)["f"])
    assert sorted(best) == [0, 1, 2, 3]


def test_coverage_weight_trades_precision_for_spread(scene):
    _, _, _, table, d2 = scene
    plain = greedy_select(table, d2, 2, lam=0.0)
    spread = greedy_select(table, d2, 2, lam=1000.0)
    a, b = set_scores(table, d2, plain), set_scores(table, d2, spread)
    assert b["coverage"] < a["coverage"]
    assert b["precision"] < a["precision"]
    assert any(j in (4, 5) for j in spread)      # a diagonal reaches the middle of the square


def test_beta_below_one_trades_recall_for_precision(scene):
    _, _, _, table, _ = scene
    # two picks: F takes the two edges of the lines; with precision weighed far more a pick never leaves them
    assert greedy_select(table, None, 2, beta=1.0) == greedy_select(table, None, 2)
    for beta in (1.0, 0.5, 0.1):
        sc = set_scores(table, None, greedy_select(table, None, 3, beta=beta))
        assert sc["precision"] == pytest.approx(1.0)
    # on candidates that all leave the lines, the precise one (the shifted edge) beats the long diagonals
    off = ink_table(torch.cat([scene[1][4:6], scene[1][6:7]]), scene[0], scene[2], width=stroke_width_px(RES),
                    tol_px=1.5)
    p = [set_scores(off, None, [i])["precision"] for i in range(3)]
    r = [set_scores(off, None, [i])["recall"] for i in range(3)]
    assert greedy_select(off, None, 1, beta=0.05) == [int(np.argmax(p))]
    assert greedy_select(off, None, 1, beta=20.0) == [int(np.argmax(r))] != [int(np.argmax(p))]
    with pytest.raises(ValueError, match="beta"):
        greedy_select(table, None, 1, beta=0.0)


def test_coverage_candidates_lie_on_the_surface_where_it_is_uncovered():
    # a 1 x 1 square of surface samples in the plane y = 0.3; one curve covers its left edge x = -0.5
    g = np.linspace(-0.5, 0.5, 41)
    gx, gz = np.meshgrid(g, g)
    surface = np.stack([gx.ravel(), np.full(gx.size, 0.3), gz.ravel()], 1)
    edge = torch.tensor([_segment((-0.5, 0.3, -0.5), (-0.5, 0.3, 0.5))])
    d2 = surface_distances(edge, surface)[0]
    cand = coverage_candidates(surface, d2, n_seeds=6, radii=(0.2,))
    assert cand.shape[1:] == (4, 3) and 6 <= len(cand) <= 12
    assert torch.allclose(cand[:, :, 1], torch.full_like(cand[:, :, 1], 0.3), atol=1e-5)   # in the plane
    mid = evaluate(cand.double(), 3)[:, 1].numpy()
    assert (mid[:, 0] > 0.0).mean() >= 0.5       # mostly in the far half, the worst covered
    # every candidate is a chord of about 2 * 0.2 through its seed, and each lowers the coverage
    length = np.linalg.norm(np.diff(evaluate(cand.double(), 64).numpy(), axis=1), axis=-1).sum(1)
    assert np.all((length > 0.15) & (length < 0.5))
    both = surface_distances(torch.cat([edge, cand]), surface)
    assert np.all(np.minimum(both[0], both[1:]).mean(1) < d2.mean())
    assert torch.equal(cand, coverage_candidates(surface, d2, n_seeds=6, radii=(0.2,)))


def test_choose_keeps_the_optimised_set_unless_a_greedy_one_is_better_and_no_worse(scene):
    _, _, _, table, d2 = scene
    # the four edges are the lines exactly: nothing beats them
    kept, rec = choose(table, d2, [0, 1, 2, 3], [0.0, 10.0], floor=0.7, target=0.0)
    assert kept == [0, 1, 2, 3] and rec["kept"] == "optimised" and set(rec["greedy"]) == {"0", "10"}
    # a worse set (both diagonals, the shifted edge, one edge) is replaced when coverage may grow to the target ...
    worse = [4, 5, 6, 0]
    kept, rec = choose(table, d2, worse, [0.0], floor=0.7, target=1.0)
    assert rec["kept"] == "0" and sorted(kept) == [0, 1, 2, 3]
    assert set_scores(table, d2, kept)["f"] > set_scores(table, d2, worse)["f"]
    # ... and kept when the edges would cover worse than it and the target is already missed
    base = set_scores(table, d2, worse)
    assert set_scores(table, d2, [0, 1, 2, 3])["coverage"] > base["coverage"]
    kept, rec = choose(table, d2, worse, [0.0], floor=0.7, target=0.0)
    assert rec["kept"] == "optimised" and kept == worse
    # whatever is kept, precision and coverage are no worse than the bounds
    for lams, floor, target in (([0.0, 1.0, 100.0], 0.9, 0.0), ([5.0, 1000.0], 0.2, 0.02)):
        kept, rec = choose(table, d2, worse, lams, floor=floor, target=target)
        sc = set_scores(table, d2, kept)
        assert sc["precision"] >= min(floor, base["precision"]) - 1e-12
        assert sc["coverage"] <= max(target, base["coverage"]) + 1e-12 and sc["f"] >= base["f"]


def test_curve_turning_is_the_tangle_metric_per_curve(scene):
    from pipeline.evaluate.lines import tangle_stats

    cams = scene[0]
    gen = torch.Generator().manual_seed(3)
    curves = torch.rand(6, 4, 3, generator=gen) - 0.5
    turn = curve_turning(curves, cams)
    uv, _ = project(evaluate(curves.double(), 64), cams)
    assert turn.mean() == pytest.approx(tangle_stats(uv.numpy())["turning"], rel=1e-9)
    assert curve_turning(torch.tensor([_segment((-0.5, 0, 0), (0.5, 0.2, 0.1))]), cams)[0] == pytest.approx(0, abs=1e-6)


def test_checks_at_the_door(scene):
    cams, cand, lines, _, _ = scene
    with pytest.raises(ValueError, match="curves"):
        ink_table(cand[:, :3], cams, lines, width=1.0, tol_px=1.0)
    with pytest.raises(ValueError, match="lines"):
        ink_table(cand, cams, lines[:2], width=1.0, tol_px=1.0)
    with pytest.raises(ValueError, match="surface"):
        surface_distances(cand, np.zeros((5, 2)))
