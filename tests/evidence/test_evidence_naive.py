"""The naive-contours baseline: aggregated points linked into straight segments."""

from __future__ import annotations

import numpy as np

from pipeline.evidence.naive import contour_segments


def test_points_on_a_line_become_a_chain_of_straight_segments():
    x = np.linspace(0, 1, 101)
    pts = np.stack([x, np.zeros_like(x), np.zeros_like(x)], 1)
    ev = {"points": np.concatenate([pts, pts + [0, 5, 0]]), "kind": np.r_[np.zeros(101), np.ones(101)]}
    seg, n = contour_segments(ev, max_len=0.015, neighbours=2)
    assert n == 101                                    # texture points are not contours
    assert len(seg) == 100                             # each consecutive pair once
    s = seg.double().numpy()
    assert np.allclose(s[:, 1], s[:, 0] + (s[:, 3] - s[:, 0]) / 3, atol=1e-6)   # straight
    assert np.allclose(np.linalg.norm(s[:, 3] - s[:, 0], axis=1), 0.01, atol=1e-6)


def test_points_too_far_apart_are_not_linked():
    ev = {"points": np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]), "kind": np.zeros(3)}
    seg, n = contour_segments(ev, max_len=0.5)
    assert n == 3 and len(seg) == 0
