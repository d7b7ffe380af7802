import numpy as np
import torch

from pipeline.geometry.curves import evaluate, furthest_point_seeds, init_curves, lengths


def test_evaluate_matches_formula():
    g = torch.Generator().manual_seed(0)
    P = torch.randn(3, 4, 3, generator=g, dtype=torch.float64)
    t = torch.tensor([0.0, 0.3, 1.0], dtype=torch.float64)
    out = evaluate(P, t)
    for i, tt in enumerate(t.tolist()):
        s = 1 - tt
        ref = s**3 * P[:, 0] + 3 * s * s * tt * P[:, 1] + 3 * s * tt * tt * P[:, 2] + tt**3 * P[:, 3]
        assert torch.allclose(out[:, i], ref)
    assert torch.allclose(out[:, 0], P[:, 0]) and torch.allclose(out[:, -1], P[:, 3])


def test_length_of_straight_curve():
    P = torch.tensor([[[0, 0, 0], [1 / 3, 0, 0], [2 / 3, 0, 0], [1, 0, 0]]], dtype=torch.float64)
    assert abs(float(lengths(P)[0]) - 1.0) < 1e-9


def _sphere(n=4000, seed=0):
    p = np.random.default_rng(seed).normal(size=(n, 3))
    return p / np.linalg.norm(p, axis=1, keepdims=True)


def test_fps_spreads_seeds_better_than_random():
    pts = _sphere()
    idx = furthest_point_seeds(pts, 20, seed=0)
    assert len(set(idx.tolist())) == 20

    def min_gap(ix):
        s = pts[ix]
        d = np.linalg.norm(s[:, None] - s[None], axis=-1) + np.eye(len(ix)) * 9
        return d.min()

    rnd = np.random.default_rng(1).choice(len(pts), 20, replace=False)
    assert min_gap(idx) > 1.5 * min_gap(rnd)


def test_fps_with_existing_avoids_them():
    pts = _sphere()
    existing = pts[pts[:, 0] > 0.5]          # a cap already covered
    idx = furthest_point_seeds(pts, 10, seed=0, existing=existing)
    assert (pts[idx, 0] < 0.5).all()


def test_init_curves_random_walk_statistics_and_determinism():
    pts = _sphere()
    a = init_curves(pts, 200 if len(pts) >= 200 else 10, sigma=0.04, seed=3)
    b = init_curves(pts, 200, sigma=0.04, seed=3)
    assert torch.equal(a, b)
    steps = (a[:, 1:] - a[:, :-1]).reshape(-1)
    assert abs(float(steps.std()) - 0.04) < 0.005
    # P0 lies on the sampled surface
    assert np.allclose(np.linalg.norm(a[:, 0].numpy(), axis=1), 1.0, atol=1e-5)
    assert not torch.equal(a, init_curves(pts, 200, sigma=0.04, seed=4))
