"""Greedy coverage selection of starting curves (pipeline.evidence.select)."""

import numpy as np
import pytest

from pipeline.evidence.chains import evidence_curves
from pipeline.evidence.select import select_coverage


def _segment(a, b, n=32):
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) * np.asarray(a, float) + t * np.asarray(b, float)


def _two_patches():
    """Surface samples on two unit-apart squares; candidate lines: three near-copies on the first, one on the second."""
    rng = np.random.default_rng(0)
    a = np.c_[rng.uniform(0, 0.3, 2000), rng.uniform(0, 0.3, 2000), np.zeros(2000)]
    b = a + [1.0, 0.0, 0.0]
    cands = np.stack([_segment([0, 0.15, 0], [0.3, 0.15, 0]), _segment([0, 0.16, 0], [0.3, 0.16, 0]),
                      _segment([0, 0.14, 0], [0.3, 0.14, 0]), _segment([1.05, 0.15, 0], [1.25, 0.15, 0])])
    return np.r_[a, b], cands


def test_coverage_selection_spreads_over_undrawn_parts():
    surf, cands = _two_patches()
    order = select_coverage(cands, np.ones(4), surf, 2)
    # one line per patch: a second copy on the first patch gains almost nothing
    assert 3 in order and len(set(order) & {0, 1, 2}) == 1


def test_coverage_gain_matches_a_brute_force_computation():
    surf, cands = _two_patches()
    cap = 0.25
    first = select_coverage(cands, np.ones(4), surf, 1, cap=cap)[0]
    d2 = np.array([np.min(((surf[:, None] - c[None]) ** 2).sum(-1), axis=1) for c in cands])
    gain = (cap ** 2 - np.minimum(d2, cap ** 2)).mean(axis=1)
    assert first == int(np.argmax(gain))


def test_placed_curves_count_as_drawn_and_weights_scale_the_gain():
    surf, cands = _two_patches()
    assert select_coverage(cands, np.ones(4), surf, 1, placed=cands[3])[0] in (0, 1, 2)
    # a weight of zero (no line support) is never worth taking
    assert 3 not in select_coverage(cands, np.array([1.0, 1.0, 1.0, 0.0]), surf, 4)


def test_stops_when_nothing_is_gained_and_checks_shapes():
    surf, cands = _two_patches()
    assert len(select_coverage(cands[:1].repeat(3, axis=0), np.ones(3), surf, 3, min_gain=1e-9)) == 1
    with pytest.raises(ValueError):
        select_coverage(cands[0], np.ones(32), surf, 1)
    with pytest.raises(ValueError):
        select_coverage(cands, np.ones(3), surf, 1)


def test_evidence_curves_coverage_order_reaches_the_second_patch():
    """Evidence with a long dense line on one side and a short one far away: by score the budget of one goes
    to the long line; with coverage over a surface that has two sides, a second curve goes far away first."""
    long = _segment([0, 0, 0], [0.6, 0, 0], 120)
    short = _segment([2.0, 0, 0], [2.25, 0, 0], 50)
    pts = np.r_[long, long + [0, 0.3, 0], short]
    ev = {"points": pts, "stability": np.ones(len(pts)), "kind": np.zeros(len(pts), dtype=np.int8)}
    surf = np.r_[_segment([0, 0, 0], [0.6, 0, 0], 200), _segment([0, 0.3, 0], [0.6, 0.3, 0], 200),
                 _segment([2.0, 0, 0], [2.25, 0, 0], 400)]
    by_score = evidence_curves(ev, 2, min_weight=0.0)
    by_cover = evidence_curves(ev, 2, min_weight=0.0, select="coverage", surface=surf)
    assert by_score[:, :, 0].max() < 1.0                 # both on the long lines
    assert by_cover[:, :, 0].max() > 1.9                 # one on the far line
    with pytest.raises(ValueError):
        evidence_curves(ev, 2, select="coverage")


def test_line_support_is_high_on_lines_every_view_draws_and_low_elsewhere():
    import torch

    from pipeline.evidence.select import line_support
    from pipeline.geometry.cameras import make_camera, project
    from pipeline.geometry.curves import evaluate
    from pipeline.raster import rasterize_polylines

    cams = [make_camera(15.0, 45.0 * i, res=96) for i in range(8)]
    line = torch.tensor([[[-0.5, 0.0, 0.0], [-0.2, 0.1, 0.0], [0.2, 0.1, 0.0], [0.5, 0.0, 0.0]]])
    with torch.no_grad():
        ink = rasterize_polylines(project(evaluate(line, 64), cams)[0], 96, 1.5)[:, 0].numpy()
    on = evaluate(line.double(), 32).numpy()
    off = on + np.array([0.0, 0.4, 0.3])                     # a parallel stroke far from the line
    # drawn in only half the views: half the support
    half = ink.copy()
    half[::2] = 0.0
    sup = line_support(np.concatenate([on, off]), cams, ink)
    assert sup[0] > 0.95 and sup[1] < 0.05
    assert abs(line_support(on, cams, half)[0] - 0.5) < 0.05
    with pytest.raises(ValueError):
        line_support(on, cams[:3], ink)
