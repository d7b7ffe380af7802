"""Chains through evidence and their Bézier fits (pipeline.evidence.chains)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.evidence.chains import bezier_points, evidence_curves, fit_bezier, trace_chains

CTRL = np.array([[-0.6, -0.2, 0.1], [-0.2, 0.5, -0.3], [0.3, -0.4, 0.2], [0.7, 0.3, 0.0]])


def segment(a, b, n, rng=None, noise=0.0):
    t = np.linspace(0.0, 1.0, n)[:, None]
    p = (1 - t) * np.asarray(a, float) + t * np.asarray(b, float)
    if rng is not None:
        p = p + rng.normal(scale=noise, size=p.shape)
    return p


def test_fit_recovers_a_known_bezier():
    t = np.sort(np.random.default_rng(0).uniform(0, 1, 60))
    t[0], t[-1] = 0.0, 1.0                            # non-uniform parameters, not arc length
    x = bezier_points(CTRL, t)
    ctrl, info = fit_bezier(x, return_info=True)
    assert ctrl.shape == (4, 3)
    assert np.abs(ctrl - CTRL).max() < 0.01, np.abs(ctrl - CTRL).max()
    dense = bezier_points(ctrl, 400)
    assert np.linalg.norm(dense - bezier_points(CTRL, 400), axis=1).max() < 0.01
    assert info["max_err"] < 1e-3
    # Chord length alone (no parameter correction) is clearly worse: the corrections matter.
    plain = fit_bezier(x, iters=0)
    assert np.abs(plain - CTRL).max() > np.abs(ctrl - CTRL).max()


def test_fit_of_a_noisy_segment_is_straight_and_short_inputs_work():
    rng = np.random.default_rng(1)
    x = segment([0, 0, 0], [0.5, 0, 0], 40, rng, 0.003)
    ctrl = fit_bezier(x)
    assert np.abs(ctrl[:, 1:]).max() < 0.01 and np.all(np.diff(ctrl[:, 0]) > 0)
    two = fit_bezier(np.array([[0, 0, 0], [0.3, 0, 0.0]]))
    assert np.allclose(two[1], [0.1, 0, 0]) and np.allclose(two[2], [0.2, 0, 0])
    with pytest.raises(ValueError):
        fit_bezier(np.zeros((1, 3)))


def test_two_separate_segments_give_two_chains():
    rng = np.random.default_rng(2)
    a = segment([-0.5, 0.0, 0.0], [0.0, 0.0, 0.0], 50, rng, 0.002)
    b = segment([0.0, 0.3, 0.2], [0.4, 0.6, 0.2], 50, rng, 0.002)
    pts = np.concatenate([a, b])
    perm = rng.permutation(len(pts))                  # input order must not matter
    chains = trace_chains(pts[perm], np.ones(len(pts)), min_points=5)
    assert len(chains) == 2
    groups = sorted(tuple(sorted({int(i >= 50) for i in perm[c]})) for c in chains)
    assert groups == [(0,), (1,)]                     # each chain holds one segment's points
    assert sorted(len(c) for c in chains) == [50, 50]
    # Ordered along the segment: consecutive points are close.
    for c in chains:
        assert np.linalg.norm(np.diff(pts[perm][c], axis=0), axis=1).max() < 0.03


def test_low_weights_are_ignored_and_sharp_turns_split():
    rng = np.random.default_rng(3)
    leg1 = segment([0, 0, 0], [0.4, 0, 0], 40, rng, 0.001)
    leg2 = segment([0.4, 0, 0], [0.4, 0.4, 0], 40, rng, 0.001)[1:]
    pts = np.concatenate([leg1, leg2])
    w = np.ones(len(pts))
    chains = trace_chains(pts, w, max_turn_deg=60.0, min_points=5)
    assert len(chains) == 2                           # the 90 degree corner splits the L
    ends = sorted(np.ptp(pts[c], axis=0).argmax() for c in chains)
    assert ends == [0, 1]
    assert len(trace_chains(pts, w, max_turn_deg=120.0, min_points=5)) == 1
    w[40:] = 0.1
    chains = trace_chains(pts, w, min_weight=0.3, min_points=5)
    assert len(chains) == 1 and (chains[0] < 40).all()


def test_evidence_curves_budget_fallback_and_determinism():
    rng = np.random.default_rng(4)
    segs = [segment([-0.6, -0.3, 0], [0.2, -0.3, 0], 120, rng, 0.002),      # longest
            segment([-0.5, 0.4, 0.3], [0.0, 0.4, 0.3], 80, rng, 0.002),
            segment([0.5, -0.5, -0.4], [0.5, -0.2, -0.4], 50, rng, 0.002)]
    pts = np.concatenate(segs + [rng.uniform(-1, 1, (300, 3))])
    stab = np.concatenate([np.full(250, 0.9), np.full(300, 0.05)])          # scattered points unstable
    ev = {"points": pts.astype(np.float32), "stability": stab.astype(np.float32),
          "kind": np.zeros(len(pts), np.int8)}
    curves = evidence_curves(ev, 10, seed=0)
    assert isinstance(curves, torch.Tensor) and curves.dtype == torch.float32
    assert curves.shape == (3, 4, 3)                  # fewer than the budget: only 3 lines exist
    for c, seg in zip(curves.numpy(), segs):          # best (longest) first, each on its segment
        d = np.linalg.norm(bezier_points(c, 50)[:, None] - seg[None], axis=2).min(1)
        assert d.max() < 0.02
    assert evidence_curves(ev, 2, seed=0).shape == (2, 4, 3)
    assert torch.equal(evidence_curves(ev, 10, seed=0), curves)
    many = {k: np.concatenate([v, v]) for k, v in ev.items()}              # duplicates: still 3 curves
    assert evidence_curves(many, 10, seed=0).shape[0] == 3
    sub = evidence_curves(ev, 10, seed=5, max_points=200)                   # seeded subset
    assert torch.equal(sub, evidence_curves(ev, 10, seed=5, max_points=200))
    none = evidence_curves({**ev, "stability": np.zeros(len(pts), np.float32)}, 10, seed=0)
    assert none.shape == (0, 4, 3)
    assert evidence_curves(ev, 10, seed=0, kinds=[1]).shape == (0, 4, 3)

