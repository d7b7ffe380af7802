"""Choosing the final curves from an over-complete pool (pipeline/optimize/select.py): its scores equal the binding line metrics on the
same renders, and greedy selection prefers strokes on lines, or spread strokes when coverage weighs."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from pipeline.optimize.ink import concat_tables, ink_table, table_part, table_subset
from pipeline.optimize.select import (choose, coverage_candidates, curve_turning, greedy_select, set_scores,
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


def _swap_scene():
    """Four views of a 3 x 3 grid of segments in the plane y = 0.3; the lines are five of them. Pool: all
    twelve grid segments and four diagonals."""
    cams = [make_camera(25.0, a, res=RES) for a in (15.0, 80.0, 160.0, 250.0)]
    g = (-0.5, 0.0, 0.5)
    segs = [_segment((x, 0.3, g[k]), (x, 0.3, g[k + 1])) for x in g for k in range(2)]
    segs += [_segment((g[k], 0.3, z), (g[k + 1], 0.3, z)) for z in g for k in range(2)]
    segs += [_segment((-0.5, 0.3, -0.5), (0.0, 0.3, 0.0)), _segment((0.0, 0.3, 0.0), (0.5, 0.3, 0.5)),
             _segment((0.5, 0.3, -0.5), (0.0, 0.3, 0.0)), _segment((0.0, 0.3, 0.0), (-0.5, 0.3, 0.5))]
    cand = torch.tensor(segs, dtype=torch.float32)
    truth = [0, 1, 4, 6, 11]
    lines = _renders(cand[truth], cams).astype(np.float32)
    table = ink_table(cand, cams, lines, width=stroke_width_px(RES), tol_px=1.5)
    gx, gz = np.meshgrid(np.linspace(-0.5, 0.5, 11), np.linspace(-0.5, 0.5, 11))
    surface = np.stack([gx.ravel(), np.full(gx.size, 0.3), gz.ravel()], 1)
    return table, surface_distances(cand, surface), truth


def test_swaps_are_scored_as_the_set_they_make_and_only_improve_within_the_bounds():
    from pipeline.optimize.select import swap_refine

    table, d2, truth = _swap_scene()
    start = [12, 13, 14, 15, 2]                        # the four diagonals and one segment off the lines
    base = set_scores(table, d2, start)
    for lam, p_min, c_max in ((0.0, 0.0, 1.0), (5.0, 0.0, 1.0), (0.0, base["precision"], base["coverage"])):
        out, hist = swap_refine(table, d2, start, p_min=p_min, c_max=c_max, lam=lam, max_swaps=20)
        assert len(out) == len(set(out)) == len(start) and hist
        objective = base["f"] - lam * base["coverage"]
        s = list(start)
        for h in hist:                                 # each record is the independent score of the new set
            s[s.index(h["out"])] = h["in"]
            sc = set_scores(table, d2, s)
            for k in ("precision", "recall", "f", "coverage"):
                assert h[k] == pytest.approx(sc[k], abs=1e-12)
            assert sc["precision"] >= p_min - 1e-12 and sc["coverage"] <= c_max + 1e-12
            assert sc["f"] - lam * sc["coverage"] > objective
            objective = sc["f"] - lam * sc["coverage"]
        assert s == out
    # coverage free, F alone: the five line segments are found exactly
    out, _ = swap_refine(table, d2, start, p_min=0.0, c_max=1.0, max_swaps=20)
    assert sorted(out) == truth and set_scores(table, d2, out)["f"] == pytest.approx(1.0)
    # no swap may raise the coverage: then a diagonal crossing the uncovered middle stays
    out, hist = swap_refine(table, d2, start, p_min=0.0, c_max=base["coverage"], max_swaps=20)
    assert all(h["coverage"] <= base["coverage"] for h in hist) and sorted(out) != truth
    # barred candidates never join, a turning cap of the set holds, max_swaps counts
    allowed = np.ones(table.n, bool)
    allowed[truth[0]] = False
    out, _ = swap_refine(table, d2, start, p_min=0.0, c_max=1.0, allowed=allowed, max_swaps=20)
    assert truth[0] not in out
    turn = np.zeros(table.n)
    turn[truth] = 3.0
    out, _ = swap_refine(table, d2, start, p_min=0.0, c_max=1.0, turning=turn, max_turning=1.2, max_swaps=20)
    assert turn[out].mean() <= 1.2 and sum(c in truth for c in out) == 2
    assert len(swap_refine(table, d2, start, p_min=0.0, c_max=1.0, max_swaps=2)[1]) == 2
    # a cost on the set's mean turning: without it the curly line segments all join, with it not all, and
    # every swap raises F - mu * mean turning
    assert sorted(swap_refine(table, d2, start, p_min=0.0, c_max=1.0, turning=turn, max_swaps=20)[0]) == truth
    out, hist = swap_refine(table, d2, start, p_min=0.0, c_max=1.0, turning=turn, mu=0.5, max_swaps=20)
    assert hist and sum(c in truth for c in out) < len(truth)
    s, objective = list(start), base["f"] - 0.5 * turn[start].mean()
    for h in hist:
        s[s.index(h["out"])] = h["in"]
        assert h["f"] - 0.5 * turn[s].mean() > objective
        objective = h["f"] - 0.5 * turn[s].mean()
    # a floor on F: coverage is bought only while F stays above it; without it, lam 100 trades F for coverage
    good = [0, 1, 4, 6, 2]
    f0 = set_scores(table, d2, good)["f"]
    floor_hist = swap_refine(table, d2, good, p_min=0.0, c_max=1.0, lam=100.0, f_min=f0, max_swaps=20)[1]
    assert all(h["f"] >= f0 for h in floor_hist)
    assert any(h["f"] < f0 for h in swap_refine(table, d2, good, p_min=0.0, c_max=1.0, lam=100.0, max_swaps=20)[1])
    with pytest.raises(ValueError, match="distinct"):
        swap_refine(table, d2, [1, 1], p_min=0.0, c_max=1.0)


def test_greedy_respects_the_turning_cap_and_the_barred_candidates():
    table, d2, truth = _swap_scene()
    assert sorted(greedy_select(table, None, 5)) == truth
    turn = np.zeros(table.n)
    turn[truth] = 3.0
    chosen = greedy_select(table, None, 5, turning=turn, max_turning=1.2)
    assert len(chosen) == 5 and turn[chosen].mean() <= 1.2 and sum(c in truth for c in chosen) == 2
    allowed = np.ones(table.n, bool)
    allowed[truth[:2]] = False
    assert not set(greedy_select(table, None, 5, allowed=allowed)) & set(truth[:2])
    # nothing left that may be taken: fewer come back
    assert len(greedy_select(table, None, 5, allowed=np.arange(table.n) < 3)) == 3


def test_choose_refines_with_swaps_within_its_bounds():
    table, d2, truth = _swap_scene()
    start = [12, 13, 14, 15, 2]
    base = set_scores(table, d2, start)
    kept, rec = choose(table, d2, start, [], floor=0.7, target=1.0, swaps=20)
    assert sorted(kept) == truth and rec["kept"] == "optimised" and len(rec["swaps"]) >= 4
    assert rec["final"] == set_scores(table, d2, kept)
    kept, rec = choose(table, d2, start, [], floor=0.7, target=0.0, swaps=20)
    assert rec["final"]["coverage"] <= base["coverage"] and rec["final"]["f"] > base["f"]
    # the turning cap is the larger of the configured one and the optimised curves' own
    turn = np.full(table.n, 2.0)
    kept, _ = choose(table, d2, start, [0.0], floor=0.0, target=1.0, turning=turn, max_turning=1.0, swaps=20)
    assert sorted(kept) == truth
    assert choose(table, d2, start, [], floor=0.7, target=1.0)[0] == start       # no swaps, no greedy: as is


def test_curve_loops_is_the_tangle_loop_rate_per_curve(scene):
    from pipeline.evaluate.lines import polyline_loops, tangle_stats
    from pipeline.optimize.select import curve_loops

    cams = scene[0]
    curl = torch.tensor([[[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0], [0.3, -0.2, 0.0]]]) * 0.4
    straight = torch.tensor([_segment((-0.5, 0, 0), (0.5, 0.2, 0.1))])
    gen = torch.Generator().manual_seed(5)
    curves = torch.cat([curl, straight, torch.rand(8, 4, 3, generator=gen) - 0.5])
    loops = curve_loops(curves, cams)
    assert loops[0] > 0 and loops[1] == 0
    uv, _ = project(evaluate(curves.double(), 64), cams)
    assert loops.mean() == pytest.approx(tangle_stats(uv.numpy())["loop_rate"], abs=1e-12)
    for i in range(len(curves)):
        assert loops[i] == pytest.approx(tangle_stats(uv.numpy()[:, i : i + 1])["loop_rate"], abs=1e-12)
    with pytest.raises(ValueError, match="polylines"):
        polyline_loops(np.zeros((2, 3, 4)))


def test_the_ink_table_holds_each_candidates_full_view_render():
    """The windowed rasterisation of the ink table gives the pixels of each candidate drawn alone on the whole
    view, also for strokes that leave the canvas, cross it or lie outside it."""
    cams = [make_camera(e, a, 2.2, 60.0, 96) for e, a in ((10, 0), (40, 120), (-20, 250))]
    g = torch.Generator().manual_seed(3)
    curves = torch.cat([(torch.rand(12, 4, 3, generator=g) - 0.5) * 1.6,            # on the canvas
                        (torch.rand(4, 4, 3, generator=g) - 0.5) * 6.0,             # partly off it
                        torch.full((1, 4, 3), 9.0)])                                # far outside
    lines = np.zeros((3, 96, 96), np.float32)
    table = ink_table(curves, cams, lines, width=stroke_width_px(96), tol_px=1.75, chunk=5)
    t = torch.linspace(0, 1, 64)
    for i, c in enumerate(curves):
        uv, _ = project(evaluate(c[None].float(), t), cams)
        full = (rasterize_polylines(uv, 96, stroke_width_px(96))[:, 0] > 0.5).numpy().reshape(3, -1)
        for v in range(3):
            got = np.sort(table.pix[(table.cand == i) & (table.view == v)])
            assert np.array_equal(got, np.flatnonzero(full[v])), (i, v)
    assert table.pix.size > 0


def test_the_tables_of_parts_join_into_the_table_of_the_whole():
    """The pool's ink table is made apart from the optimised curves' (CandidatePool beside stage II): the tables
    of consecutive parts, joined, are exactly the table of all the candidates, whatever the rasteriser's chunks;
    and a part (or any subset) cut out of a table is the table of those candidates alone."""
    cams = [make_camera(e, a, 2.2, 60.0, 96) for e, a in ((10, 0), (40, 120), (-20, 250))]
    g = torch.Generator().manual_seed(5)
    curves = (torch.rand(23, 4, 3, generator=g) - 0.5) * 1.4
    t = torch.linspace(0, 1, 64)
    uv, _ = project(evaluate(curves[::4], t), cams)                  # some candidates lie on lines, most do not
    lines = (rasterize_polylines(uv.reshape(3, 1, -1, 2), 96, stroke_width_px(96))[:, 0] > 0.5).numpy().astype(np.float32)
    kw = {"width": stroke_width_px(96), "tol_px": 1.5}
    whole = ink_table(curves, cams, lines, **kw)
    cuts = [0, 7, 8, 23]
    parts = [ink_table(curves[a:b], cams, lines, chunk=3, **kw) for a, b in zip(cuts[:-1], cuts[1:])]
    joined = concat_tables(parts)
    fields = ("cand", "view", "pix", "on_line", "hit_cand", "hit_view", "hit_pix", "n_lines")
    assert joined.n == whole.n and whole.hit_cand.size > 0
    for f in fields:
        assert np.array_equal(getattr(joined, f), getattr(whole, f)), f
        assert getattr(joined, f).dtype == getattr(whole, f).dtype, f
    for (a, b), part in zip(zip(cuts[:-1], cuts[1:]), parts):
        cut = table_part(whole, a, b)
        assert cut.n == part.n
        for f in fields:
            assert np.array_equal(getattr(cut, f), getattr(part, f)), (a, f)
    some = np.array([1, 4, 5, 11, 22])
    alone, cut = ink_table(curves[some], cams, lines, **kw), table_subset(whole, some)
    assert cut.n == alone.n
    for f in fields:
        assert np.array_equal(getattr(cut, f), getattr(alone, f)), ("subset", f)
    with pytest.raises(ValueError):
        concat_tables([])
