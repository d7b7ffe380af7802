"""Which texture strokes join the kept curves (pipeline/optimize/texture.py): the greedy choice is the one a brute
force over :func:`pipeline.optimize.select.set_scores` makes, step by step, within the geometric budget; its
running counts equal the scores of the set they count."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.geometry.cameras import make_camera
from pipeline.optimize.ink import ink_table
from pipeline.optimize.select import set_scores
from pipeline.optimize.texture import MIN_LOSS, SetCounts, add_texture_strokes
from pipeline.raster import stroke_width_px
from tests.optimize.test_select import RES, _renders, _segment


@pytest.fixture(scope="module")
def tables():
    """A square's four edges are the geometric lines and the kept curves; a cross inside it is the texture;
    the candidates: the cross's two arms (on texture), two diagonals (off every line), a half arm."""
    cams = [make_camera(20.0, a, res=RES) for a in (10.0, 100.0, 200.0, 290.0)]
    s = 0.5
    corners = [(-s, 0.3, -s), (s, 0.3, -s), (s, 0.3, s), (-s, 0.3, s)]
    kept = [_segment(corners[i], corners[(i + 1) % 4]) for i in range(4)]
    arms = [_segment((-0.3, 0.3, 0.0), (0.3, 0.3, 0.0)), _segment((0.0, 0.3, -0.3), (0.0, 0.3, 0.3))]
    diags = [_segment(corners[0], corners[2]), _segment(corners[1], corners[3])]
    half = [_segment((0.0, 0.3, 0.0), (0.3, 0.3, 0.0))]
    curves = torch.tensor(kept + arms + diags + half, dtype=torch.float32)
    geo_lines = _renders(curves[:4], cams)
    all_lines = geo_lines | _renders(curves[4:6], cams)
    w = stroke_width_px(RES)
    geo = ink_table(curves, cams, geo_lines.astype(np.float32), width=w, tol_px=1.5)
    every = ink_table(curves, cams, all_lines.astype(np.float32), width=w, tol_px=1.5)
    return geo, every


def _brute(geo, every, n_kept, max_new, max_loss):
    """The greedy choice by exchange rate, every set scored from scratch by set_scores."""
    chosen = list(range(n_kept))
    f0 = set_scores(geo, None, chosen)["f"]
    out = []
    while len(out) < max_new:
        fa, fg = set_scores(every, None, chosen)["f"], set_scores(geo, None, chosen)["f"]
        best, best_rate = None, -np.inf
        for j in range(n_kept, geo.n):
            if j in chosen:
                continue
            ga, gg = set_scores(every, None, chosen + [j])["f"], set_scores(geo, None, chosen + [j])["f"]
            if ga - fa <= 1e-12 or gg < f0 - max_loss:
                continue
            rate = (ga - fa) / max(fg - gg, MIN_LOSS)
            if rate > best_rate + 1e-9:
                best, best_rate = j, rate
        if best is None:
            break
        chosen.append(best)
        out.append(best)
    return out


def test_counts_equal_the_scores_of_the_set(tables):
    geo, every = tables
    for chosen in ([0, 1, 2, 3], [0, 4, 6], [1, 2, 3, 4, 5, 8]):
        c = SetCounts(every, chosen)
        assert c.f() == pytest.approx(set_scores(every, None, chosen)["f"], abs=1e-12)
        with_j = c.f_with()
        for j in range(every.n):
            assert with_j[j] == pytest.approx(set_scores(every, None, sorted(set(chosen) | {j}))["f"], abs=1e-12)


@pytest.mark.parametrize("max_loss", [0.0, 0.05, 0.2, 1.0])
def test_greedy_is_the_brute_force_choice_within_the_budget(tables, max_loss):
    geo, every = tables
    chosen, rec = add_texture_strokes(geo, every, 4, max_new=5, max_loss=max_loss)
    assert chosen == _brute(geo, every, 4, 5, max_loss)
    assert rec["f_all"][0] == pytest.approx(set_scores(every, None, [0, 1, 2, 3])["f"], abs=1e-5)
    assert rec["f_geometry"][-1] == pytest.approx(set_scores(geo, None, [0, 1, 2, 3] + chosen)["f"], abs=1e-5)
    assert min(rec["f_geometry"]) >= rec["f_geometry"][0] - max_loss - 1e-9


def test_the_cross_is_drawn_cheapest_first_and_the_diagonals_never(tables):
    geo, every = tables
    chosen, rec = add_texture_strokes(geo, every, 4, max_new=5, max_loss=1.0)
    assert chosen[0] == 8 and set(chosen) == {4, 5, 8}      # the half arm costs least; then the cross is whole
    assert rec["f_all"][-1] == pytest.approx(1.0)
    assert rec["stop"] == "line F of all lines"
    assert add_texture_strokes(geo, every, 4, max_new=1, max_loss=1.0)[0] == chosen[:1]
    barred = np.ones(geo.n, bool)
    barred[[4, 5]] = False
    assert not {4, 5} & set(add_texture_strokes(geo, every, 4, max_new=5, max_loss=1.0, allowed=barred)[0])


def test_tables_of_different_curves_are_refused(tables):
    geo, every = tables
    from pipeline.optimize.ink import table_part

    with pytest.raises(ValueError, match="same curves"):
        add_texture_strokes(geo, table_part(every, 0, 5), 4, max_new=1, max_loss=0.1)
