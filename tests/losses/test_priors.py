"""Fold prior, evidence attraction and the clamped chamfer: values against hand computations, gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.losses.evidence import EvidenceAttraction
from pipeline.losses.line import LineLoss
from pipeline.losses.regularizers import fold_prior


def _line(a, b):
    a, b = torch.tensor(a, dtype=torch.float64), torch.tensor(b, dtype=torch.float64)
    return torch.stack([a + (b - a) * k / 3.0 for k in range(4)])[None]


def test_fold_prior_is_zero_for_straight_and_gentle_curves():
    assert float(fold_prior(_line([0, 0, 0], [1, 0, 0]))) == 0.0
    gentle = torch.tensor([[[0, 0, 0], [0.3, 0.1, 0], [0.7, 0.1, 0], [1, 0, 0]]], dtype=torch.float64)
    assert float(fold_prior(gentle)) == 0.0


def test_fold_prior_charges_a_hook_by_hand_computed_amounts():
    # legs (1,0,0), (0,1,0), (-1,0,0): turns of 90 deg (cos 0, free) and 90 deg (free): polygon 3, chord 1
    hook = torch.tensor([[[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]], dtype=torch.float64)
    assert abs(float(fold_prior(hook, max_ratio=1.8)) - (3.0 - 1.8 * 1.0)) < 1e-9
    # a leg that turns back (180 deg): relu(-cos) = 1 for that joint
    back = torch.tensor([[[0, 0, 0], [1, 0, 0], [0.5, 0, 0], [2, 0, 0]]], dtype=torch.float64)
    poly, chord = 1.0 + 0.5 + 1.5, 2.0
    want = (1.0 + 1.0) + max(0.0, poly - 1.8 * chord)
    assert abs(float(fold_prior(back, max_ratio=1.8)) - want) < 1e-6


def test_fold_prior_gradcheck():
    g = torch.Generator().manual_seed(0)
    c = torch.randn(3, 4, 3, generator=g, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x: fold_prior(x, 1.2), (c,), eps=1e-6, atol=1e-5)


def test_fold_prior_descent_unfolds_a_loop():
    loop = torch.tensor([[[0, 0, 0], [1, 1, 0], [-1, 1, 0], [0.1, 0, 0]]], requires_grad=True)
    opt = torch.optim.Adam([loop], lr=0.02)
    first = float(fold_prior(loop).detach())
    for _ in range(300):
        opt.zero_grad()
        fold_prior(loop).backward()
        opt.step()
    assert first > 1.0 and float(fold_prior(loop)) < 0.05 * first


def test_evidence_attraction_matches_a_direct_computation_and_pulls_onto_the_evidence():
    rng = np.random.default_rng(0)
    ev = np.stack([np.linspace(-1, 1, 200), np.zeros(200), np.zeros(200)], 1)
    stab = rng.uniform(0.5, 1.0, 200)
    att = EvidenceAttraction(ev, stab, min_stability=0.3, max_points=10_000)
    x = torch.tensor(rng.normal(size=(1, 50, 3)) * 0.3, dtype=torch.float32, requires_grad=True)
    val = att(x)
    xs = x.detach().reshape(-1, 3).numpy()
    d = ((xs[:, None] - ev[None]) ** 2).sum(-1)
    j = d.argmin(1)
    c2e = (stab[j] * d[np.arange(len(xs)), j]).sum() / stab[j].sum()
    i = d.argmin(0)
    e2c = (stab * d[i, np.arange(len(ev))]).sum() / stab.sum()
    assert abs(float(val) - (c2e + e2c)) < 1e-4
    val.backward()
    assert torch.isfinite(x.grad).all() and float(x.grad.abs().sum()) > 0
    # points already drawn by a frozen curve do not pull the new curve
    frozen = torch.tensor(ev[None], dtype=torch.float32)
    assert float(att(x.detach(), frozen)) < float(val) - 1e-6


def test_evidence_below_the_threshold_is_ignored():
    att = EvidenceAttraction(np.zeros((5, 3)), np.full(5, 0.1), min_stability=0.3)
    assert len(att) == 0 and float(att(torch.ones(1, 4, 3))) == 0.0


def test_clamped_chamfer_leaves_far_targets_without_pull():
    res = 64
    tgt = torch.zeros(1, 1, res, res)
    tgt[0, 0, 50, 10:54] = 1.0                        # a target line far from the curve
    uv = torch.tensor([[[10.0, 5.0], [30.0, 5.0], [54.0, 5.0]]], requires_grad=True)
    ink = torch.zeros(1, 1, res, res)
    grads = {}
    for radius in (0.0, 8.0):
        loss = LineLoss(tgt, levels=1, w_pyramid=0.0, w_chamfer=1.0, chamfer_radius=radius)
        uv.grad = None
        total, parts = loss(ink, torch.tensor([0]), uv)
        total.backward()
        grads[radius] = uv.grad.clone()
    # descent moves the curve down (+v, gradient < 0) towards the line; the clamp removes the target -> curve
    # part of that pull and leaves only the curve -> target term
    assert float(grads[0.0][..., 1].sum()) < float(grads[8.0][..., 1].sum()) < 0


def test_coverage_term_matches_brute_force_and_has_exact_gradients():
    import numpy as np

    from pipeline.losses.regularizers import coverage_term

    g = torch.Generator().manual_seed(0)
    surf = torch.rand(50, 3, generator=g, dtype=torch.float64)
    samples = torch.rand(20, 3, generator=g, dtype=torch.float64, requires_grad=True)
    cap = 0.3
    val = float(coverage_term(surf, samples, cap))
    s, c = surf.numpy(), samples.detach().numpy()
    d2 = np.array([min(((p - q) ** 2).sum() for q in c) for p in s])
    assert val == pytest.approx(float(np.minimum(d2, cap ** 2).mean()), rel=1e-10)
    assert torch.autograd.gradcheck(lambda x: coverage_term(surf, x, cap), (samples,))
    # a curve sample that is nobody's nearest, or beyond the cap for all, gets no pull
    far = torch.cat([samples.detach(), torch.tensor([[9.0, 9.0, 9.0]], dtype=torch.float64)]).requires_grad_(True)
    coverage_term(surf, far, cap).backward()
    assert float(far.grad[-1].abs().sum()) == 0.0
