"""Which texture strokes join the kept curves (pipeline/optimize/texture.py): the greedy choice is the one a brute
force makes (every set's geometric F by :func:`pipeline.optimize.select.set_scores`, its colour edge drawn by
point-to-curve distances), step by step, within the geometric budget; its running counts equal the scores of the
set they count."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.geometry.cameras import make_camera
from pipeline.optimize.ink import ink_table
from pipeline.optimize.select import set_scores
from pipeline.geometry.curves import evaluate
from pipeline.optimize.texture import MIN_LOSS, SetCounts, add_texture_strokes, drawn_points
from pipeline.raster import stroke_width_px
from tests.optimize.test_select import RES, _renders, _segment


@pytest.fixture(scope="module")
def tables():
    """A square's four edges are the geometric lines and the kept curves; a cross inside it is the texture (its
    colour-edge points); the candidates: the cross's two arms (on texture), two diagonals (off every line, through
    the cross's centre), a half arm."""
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
    t = np.linspace(-0.3, 0.3, 61)
    points = np.concatenate([np.stack([t, np.full_like(t, 0.3), 0 * t], 1), np.stack([0 * t, np.full_like(t, 0.3), t], 1)])
    return geo, every, points, curves


def _drawn(curves, chosen, points) -> float:
    """Share of the points within 0.02 of the chosen curves (256 samples each), from the distances."""
    samples = evaluate(curves[chosen].double(), 256).reshape(-1, 3).numpy()
    d = np.sqrt(((points[:, None] - samples[None]) ** 2).sum(-1)).min(axis=1)
    return float((d <= 0.02).mean())


def _brute(geo, curves, points, n_kept, max_new, max_loss):
    """The greedy choice by exchange rate, every set scored from scratch."""
    chosen = list(range(n_kept))
    f0 = set_scores(geo, None, chosen)["f"]
    out = []
    while len(out) < max_new:
        fa, fg = _drawn(curves, chosen, points), set_scores(geo, None, chosen)["f"]
        best, best_rate = None, -np.inf
        for j in range(n_kept, geo.n):
            if j in chosen:
                continue
            ga, gg = _drawn(curves, chosen + [j], points), set_scores(geo, None, chosen + [j])["f"]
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
    geo, every, _, _ = tables
    for chosen in ([0, 1, 2, 3], [0, 4, 6], [1, 2, 3, 4, 5, 8]):
        c = SetCounts(every, chosen)
        assert c.f() == pytest.approx(set_scores(every, None, chosen)["f"], abs=1e-12)
        with_j = c.f_with()
        for j in range(every.n):
            assert with_j[j] == pytest.approx(set_scores(every, None, sorted(set(chosen) | {j}))["f"], abs=1e-12)


@pytest.mark.parametrize("max_loss", [0.0, 0.05, 0.2, 1.0])
def test_greedy_is_the_brute_force_choice_within_the_budget(tables, max_loss):
    geo, _, points, curves = tables
    covers = drawn_points(curves, points, 0.02)
    chosen, rec = add_texture_strokes(geo, covers, len(points), 4, max_new=5, max_loss=max_loss)
    assert chosen == _brute(geo, curves, points, 4, 5, max_loss)
    assert rec["drawn"][-1] == pytest.approx(_drawn(curves, list(range(4)) + chosen, points), abs=1e-5)
    assert rec["f_geometry"][-1] == pytest.approx(set_scores(geo, None, [0, 1, 2, 3] + chosen)["f"], abs=1e-5)
    assert min(rec["f_geometry"]) >= rec["f_geometry"][0] - max_loss - 1e-9


def test_the_cross_is_drawn_by_its_arms_and_the_diagonals_never(tables):
    geo, _, points, curves = tables
    covers = drawn_points(curves, points, 0.02)
    chosen, rec = add_texture_strokes(geo, covers, len(points), 4, max_new=5, max_loss=1.0)
    assert set(chosen) == {4, 5}     # the arms draw most per loss; then the half arm draws nothing new
    assert rec["drawn"][0] == 0.0 and rec["drawn"][-1] == pytest.approx(1.0)
    assert rec["stop"] == "colour edges drawn"
    assert add_texture_strokes(geo, covers, len(points), 4, max_new=1, max_loss=1.0)[0] == chosen[:1]
    barred = np.ones(geo.n, bool)
    barred[[4, 5]] = False
    second = add_texture_strokes(geo, covers, len(points), 4, max_new=5, max_loss=1.0, allowed=barred)[0]
    assert second[0] == 8 and not {4, 5} & set(second)   # without the arms: the half arm before a diagonal


def test_one_point_set_per_curve_of_the_table(tables):
    geo, _, points, curves = tables
    with pytest.raises(ValueError, match="point sets"):
        add_texture_strokes(geo, drawn_points(curves[:5], points, 0.02), len(points), 4, max_new=1, max_loss=0.1)
