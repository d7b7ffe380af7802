"""The final choice of strokes under one budget (pipeline/optimize/strokes.py): its running counts are the scores
of the set they count (set_scores, from scratch), and its result is what it promises: at most the budget, every
stroke's gain above min_gain, no add / remove / swap left that raises F (checked by brute force over every
neighbouring set), the geometric strokes kept within the guard."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from pipeline.geometry.cameras import make_camera
from pipeline.geometry.curves import evaluate
from pipeline.optimize.ink import ink_table, stroke_footprints
from pipeline.optimize.select import set_scores
from pipeline.optimize.strokes import SetInk, choose_strokes, drawn_points
from pipeline.raster import stroke_width_px
from tests.optimize.test_select import RES, _renders, _segment


@pytest.fixture(scope="module")
def tables():
    """A square's four edges are the geometric lines and the first four geometric curves, a fifth geometric curve
    duplicates an edge and a sixth lies inside, off every line (a dash on a flat face); a cross inside the square
    is the texture; the candidates: the cross's two arms, two diagonals (off every line), a half arm."""
    cams = [make_camera(20.0, a, res=RES) for a in (10.0, 100.0, 200.0, 290.0)]
    s = 0.5
    corners = [(-s, 0.3, -s), (s, 0.3, -s), (s, 0.3, s), (-s, 0.3, s)]
    edges = [_segment(corners[i], corners[(i + 1) % 4]) for i in range(4)]
    dup = [_segment((-s + 0.004, 0.3, -s), (s - 0.004, 0.3, -s))]
    dash = [_segment((-0.2, 0.3, 0.25), (0.2, 0.3, 0.25))]
    arms = [_segment((-0.3, 0.3, 0.0), (0.3, 0.3, 0.0)), _segment((0.0, 0.3, -0.3), (0.0, 0.3, 0.3))]
    diags = [_segment(corners[0], corners[2]), _segment(corners[1], corners[3])]
    half = [_segment((0.0, 0.3, 0.0), (0.3, 0.3, 0.0))]
    curves = torch.tensor(edges + dup + dash + arms + diags + half, dtype=torch.float32)
    geo_lines = _renders(curves[:4], cams)
    union_lines = geo_lines | _renders(curves[6:8], cams)
    w = stroke_width_px(RES)
    union = ink_table(curves, cams, union_lines.astype(np.float32), width=w, tol_px=1.5)
    geo = ink_table(curves[:6], cams, geo_lines.astype(np.float32), width=w, tol_px=1.5)
    return union, geo, curves, (cams, w, union_lines)


def test_counts_equal_the_scores_of_the_set(tables):
    union, _, _, _ = tables
    for chosen in ([0, 1, 2, 3], [0, 6, 8], [1, 2, 3, 6, 7, 10]):
        c = SetInk(union, chosen)
        assert c.f() == pytest.approx(set_scores(union, None, chosen)["f"], abs=1e-12)
        added = c.f_added()
        for j in range(union.n):
            assert added[j] == pytest.approx(set_scores(union, None, sorted(set(chosen) | {j}))["f"], abs=1e-12)
        removed = c.f_removed()
        for k, j in enumerate(c.members):
            assert removed[k] == pytest.approx(set_scores(union, None, [i for i in chosen if i != j])["f"], abs=1e-12)
        for j in list(chosen):      # removing what was added leaves the counts of the rest
            c.add(j, -1)
            assert c.f() == pytest.approx(set_scores(union, None, c.members)["f"], abs=1e-12)


def test_a_table_from_footprints_made_before_is_the_same_table(tables):
    union, _, curves, (cams, w, lines) = tables
    again = ink_table(curves, cams, lines.astype(np.float32), width=w, tol_px=1.5,
                      footprints=stroke_footprints(curves, cams, width=w))
    for k in ("cand", "view", "pix", "on_line", "hit_cand", "hit_view", "hit_pix", "n_lines"):
        np.testing.assert_array_equal(getattr(again, k), getattr(union, k))


def _f(table, chosen):
    return set_scores(table, None, sorted(chosen))["f"] if chosen else 0.0


@pytest.mark.parametrize("budget,max_loss", [(6, 1.0), (5, 1.0), (4, 1.0), (6, 0.0), (3, 0.05)])
def test_the_choice_is_a_local_optimum_within_the_budget_and_the_guard(tables, budget, max_loss):
    union, geo, _, _ = tables
    n_geo, min_gain = 6, 1e-4
    kept, rec = choose_strokes(union, geo, n_geo, budget, max_loss=max_loss, min_gain=min_gain)
    if budget >= n_geo:                                      # the guard's reference: the geometric curves,
        f_ref = _f(geo, range(n_geo))
    else:                                                    # or the best of them the budget holds
        alone, _ = choose_strokes(geo, geo, n_geo, budget, max_loss=np.inf, min_gain=min_gain)
        f_ref = _f(geo, alone)
    assert rec["f_geometry_reference"] == pytest.approx(f_ref, abs=1e-5)

    def fg(s):
        return _f(geo, [j for j in s if j < n_geo])

    def admissible(s, before):
        return len(s) <= budget and (fg(s) >= f_ref - max_loss - 1e-12 or fg(s) > fg(before) + 1e-12)

    assert len(kept) <= budget
    f = _f(union, kept)
    assert rec["f"][-1] == pytest.approx(f, abs=1e-5)
    for j in kept:                                           # every stroke earns its place
        assert f - _f(union, [i for i in kept if i != j]) > min_gain
    rest = [j for j in range(union.n) if j not in kept]
    for j in rest:                                           # no addition within the budget and the guard pays
        s = kept + [j]
        assert not (admissible(s, kept) and _f(union, s) > f + min_gain)
    for i, j in itertools.product(kept, rest):               # no swap of the weakest (all of them here) pays
        s = [k for k in kept if k != i] + [j]
        assert not (admissible(s, s[:-1]) and _f(union, s) > f + min_gain)


def test_the_duplicate_and_the_dash_leave_and_the_cross_arms_come_in(tables):
    union, geo, curves, _ = tables
    kept, rec = choose_strokes(union, geo, 6, 6, max_loss=1.0, min_gain=0.0)
    # the square's edges (the first or its duplicate, not both), the cross's arms; the dash leaves
    assert {1, 2, 3, 6, 7} <= set(kept) and len({0, 4} & set(kept)) == 1 and 5 not in kept
    assert {"remove"} <= {s[0] for s in rec["steps"]} and all(g > 0 for g in rec["gains"])
    # a budget of four: the arms take two edges' places only while the edges still draw the square
    kept4, _ = choose_strokes(union, geo, 6, 4, max_loss=0.0, min_gain=0.0)
    assert set(kept4) <= {0, 1, 2, 3, 4} and len(kept4) == 4
    barred = np.ones(union.n, bool)
    barred[[6, 7]] = False
    kept_b, _ = choose_strokes(union, geo, 6, 6, max_loss=1.0, min_gain=0.0, allowed=barred)
    assert not {6, 7} & set(kept_b) and 10 in kept_b        # without the arms: the half arm on the cross


def test_drawn_points_are_those_within_the_radius():
    curve = torch.tensor([_segment((-0.5, 0.0, 0.0), (0.5, 0.0, 0.0))], dtype=torch.float32)
    pts = np.array([[0.0, 0.01, 0.0], [0.0, 0.03, 0.0], [0.6, 0.0, 0.0], [0.2, 0.0, 0.019]])
    assert drawn_points(curve, pts, 0.02)[0].tolist() == [0, 3]
    samples = evaluate(curve.double(), 256)[0].numpy()
    assert np.sqrt(((pts[:, None] - samples[None]) ** 2).sum(-1)).min(1)[3] <= 0.02


def test_tables_of_other_candidates_are_refused(tables):
    union, geo, _, _ = tables
    with pytest.raises(ValueError, match="geometric"):
        choose_strokes(union, geo, 5, 6, max_loss=0.1)


def test_prunes_that_leave_the_set_over_its_tangle_bound_untangle_it(tables):
    union, geo, _, _ = tables
    turning = np.array([0.1, 3.0, 3.0, 0.1, 0.1, 0.1, 0.5, 0.5, 0.5, 0.5, 0.5])   # two curly edges, straight others
    cap = max(1.0, turning[:6].mean())
    kept, rec = choose_strokes(union, geo, 6, 6, max_loss=1.0, min_gain=0.0, turning=turning, max_turning=1.0)
    assert turning[kept].mean() <= cap + 1e-9
    untangled = [s[1] for s in rec["steps"] if s[0] == "untangle"]
    assert untangled and set(untangled) <= {1, 2} and not set(untangled) & set(kept)
    # without the bound the curly edges stay
    free, _ = choose_strokes(union, geo, 6, 6, max_loss=1.0, min_gain=0.0, turning=turning, max_turning=10.0)
    assert {1, 2} <= set(free)


def test_the_loop_bound_holds_for_the_set_as_for_its_turning(tables):
    union, geo, _, _ = tables
    loops = np.zeros(union.n)
    loops[[1, 2]] = 0.2                                     # two edges cross themselves from some side
    cap = max(0.05, loops[:6].mean())
    kept, rec = choose_strokes(union, geo, 6, 6, max_loss=1.0, min_gain=0.0, loops=loops, max_loops=0.05)
    assert loops[kept].mean() <= cap + 1e-9
    untangled = [s[1] for s in rec["steps"] if s[0] == "untangle"]
    assert untangled and set(untangled) <= {1, 2} and not set(untangled) & set(kept)
    loops[6] = 1.0                                          # an arm that loops everywhere never joins
    kept_b, _ = choose_strokes(union, geo, 6, 6, max_loss=1.0, min_gain=0.0, loops=loops, max_loops=0.05)
    assert 6 not in kept_b
    free, _ = choose_strokes(union, geo, 6, 6, max_loss=1.0, min_gain=0.0, loops=loops, max_loops=1.0)
    assert {1, 2, 6} <= set(free)


def test_a_lone_stroke_over_the_tangle_bound_is_untangled(tables):
    union, geo, _, _ = tables
    loops = np.full(union.n, 0.3)
    loops[5] = 0.0                                          # the start's mean (0.25) is the bound
    for budget in (1, 2):                                   # the strokes left are all at 0.3: each is the set's mean
        kept, rec = choose_strokes(union, geo, 6, budget, max_loss=1.0, min_gain=0.0, loops=loops, max_loops=0.01)
        assert not kept or loops[kept].mean() <= loops[:6].mean() + 1e-9


def test_the_loop_bound_holds_in_every_group_of_views_not_only_on_their_average(tables):
    union, geo, _, _ = tables
    rings = np.zeros((union.n, 2))
    rings[[1, 2], 0] = 0.2                                  # two edges loop, but only from the low ring of views
    # on the average of the two rings the set stays within the bound after the prunes: nothing is untangled
    kept_avg, rec_avg = choose_strokes(union, geo, 6, 6, max_loss=1.0, min_gain=0.0, loops=rings.mean(1),
                                       max_loops=0.05)
    assert not [s for s in rec_avg["steps"] if s[0] == "untangle"] and {1, 2} <= set(kept_avg)
    kept, rec = choose_strokes(union, geo, 6, 6, max_loss=1.0, min_gain=0.0, loops=rings, max_loops=0.05)
    untangled = [s[1] for s in rec["steps"] if s[0] == "untangle"]
    assert untangled and set(untangled) <= {1, 2}
    assert rings[kept, 0].mean() <= max(0.05, rings[:6, 0].mean()) + 1e-9


def test_a_start_set_leaves_the_other_geometric_curves_as_candidates(tables):
    union, geo, _, _ = tables
    kept, rec = choose_strokes(union, geo, 6, 6, max_loss=1.0, min_gain=0.0, start=[0, 1, 2, 4, 5])
    assert rec["f"][0] == pytest.approx(SetInk(union, [0, 1, 2, 4, 5]).f(), abs=1e-5)   # the record rounds
    assert 3 in kept                                        # the edge left out of the start comes in
