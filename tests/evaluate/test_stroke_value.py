"""Stroke value (pipeline/evaluate/strokes.py, metrics.md "Stroke value") against the obvious computation: every
leave-one-out set rendered with render_curves and scored with the line metric itself."""

import numpy as np
import pytest
import torch

from pipeline.evaluate.lines import line_scores
from pipeline.evaluate.strokes import stroke_gains, stroke_value_metrics
from pipeline.geometry.cameras import novel_views
from pipeline.render.curves import render_curves


def _curves() -> torch.Tensor:
    """Two strokes on the target's lines, one on top of another (a duplicate), one far from every line, one crossing."""
    line = [[-0.6, 0.0, 0.0], [-0.2, 0.05, 0.0], [0.2, -0.05, 0.0], [0.6, 0.0, 0.0]]
    ring = [[0.0, -0.5, 0.3], [0.3, -0.5, 0.3], [0.3, -0.5, -0.3], [0.0, -0.5, -0.3]]
    far = [[-0.5, 0.6, 0.5], [-0.3, 0.7, 0.5], [-0.1, 0.7, 0.5], [0.1, 0.6, 0.5]]
    cross = [[0.0, -0.6, 0.0], [0.02, -0.2, 0.0], [-0.02, 0.2, 0.0], [0.0, 0.6, 0.0]]
    dup = [[p[0] + 0.003, p[1], p[2]] for p in line]
    return torch.tensor([line, ring, far, cross, dup], dtype=torch.float32)


def _reference(curves, cams, lines):
    def f(c):
        ink = render_curves(c, cams, width_at_512=3.0)
        return line_scores(list(ink[:, 0].numpy()), list(lines.astype(np.float32)), taus=(4.0,))["line_f"]
    full = f(curves)
    return np.array([full - f(torch.cat([curves[:i], curves[i + 1:]])) for i in range(len(curves))]), full


@pytest.mark.parametrize("res", [96, 160])
def test_gains_equal_the_leave_one_out_renders_scored_by_the_line_metric(res):
    cams = novel_views(res=res)[::4]
    curves = _curves()
    # the target: what the first two strokes draw, plus a line no stroke draws
    lines = render_curves(curves[:2], cams, width_at_512=3.0)[:, 0].numpy() > 0.5
    lines[:, res // 8, res // 4: res // 2] = True
    gains, f = stroke_gains(curves, cams, lines)
    ref, f_ref = _reference(curves, cams, lines)
    assert f == pytest.approx(f_ref, abs=1e-12)
    np.testing.assert_allclose(gains, ref, atol=1e-12)
    assert gains[2] < 0                                    # ink off every line: leaving it out draws better
    assert gains[1] > 0                                    # the only stroke on the ring


def test_the_metrics_name_the_idle_share_and_the_gains():
    cams = novel_views(res=96)[::6]
    curves = _curves()
    lines = render_curves(curves[:2], cams, width_at_512=3.0)[:, 0].numpy() > 0.5
    m = stroke_value_metrics(curves, cams, lines)
    gains, f = stroke_gains(curves, cams, lines)
    assert m["idle_strokes"] == pytest.approx(np.mean(gains <= 0)) and m["idle_strokes"] >= 0.2
    assert m["stroke_gain_min"] == pytest.approx(gains.min()) and m["stroke_gain_median"] == pytest.approx(np.median(gains))
    assert stroke_value_metrics(curves[:0], cams, lines)["idle_strokes"] is None
