"""Tests of pipeline.raster: the fast sparse rasterizer against the dense reference, pixel-level
semantics, gradients (gradcheck and a small optimisation) and input checks."""

from __future__ import annotations

import math

import pytest
import torch

from pipeline.raster import (rasterize_polylines, rasterize_polylines_dense, recommended_samples,
                             stroke_width_px)


def _random_curves(V: int, C: int, S: int, res: int, seed: int, dtype=torch.float32) -> torch.Tensor:
    """Smooth random polylines (V, C, S, 2); starts spread over and beyond the canvas."""
    g = torch.Generator().manual_seed(seed)
    start = (torch.rand(V, C, 1, 2, generator=g, dtype=torch.float64) * 1.4 - 0.2) * res
    heading = torch.rand(V, C, 1, generator=g, dtype=torch.float64) * 2 * math.pi
    turn = torch.cumsum(torch.randn(V, C, S - 1, generator=g, dtype=torch.float64) * 0.3, dim=2)
    ang = heading + turn
    step = (0.02 + 0.04 * torch.rand(V, C, 1, generator=g, dtype=torch.float64)) * res
    steps = torch.stack([torch.cos(ang), torch.sin(ang)], dim=-1) * step.unsqueeze(-1)
    pts = torch.cat([start, start + torch.cumsum(steps, dim=2)], dim=2)
    return pts.to(dtype)


def _line(p0, p1, S: int, dtype=torch.float32) -> torch.Tensor:
    t = torch.linspace(0, 1, S, dtype=torch.float64).unsqueeze(1)
    return ((1 - t) * torch.tensor(p0, dtype=torch.float64) + t * torch.tensor(p1, dtype=torch.float64)).to(dtype)


# ---------------------------------------------------------------------------------------- agreement
@pytest.mark.parametrize("res, width", [(64, 3.0), (64, 1.3125), (128, 3.0), (128, 0.8), (128, 5.5)])
def test_matches_dense_reference(res, width):
    pts = _random_curves(V=2, C=7, S=14, res=res, seed=res + int(10 * width))
    # curve 0 straddles the left border (its middle sample on it), curve 3 starts at the centre
    pts[:, 0] += torch.tensor([0.0, res / 2]) - pts[:, 0, 7:8]
    pts[:, 3] += torch.tensor([res / 2, res / 2]) - pts[:, 3, :1]
    assert bool((pts[:, 0, :, 0] < 0).any() and (pts[:, 0, :, 0] > 0).any())
    mask = torch.ones(7, dtype=torch.bool)
    mask[3] = False
    fast = rasterize_polylines(pts, res, width, curve_mask=mask)
    dense = rasterize_polylines_dense(pts, res, width, curve_mask=mask)
    assert fast.shape == (2, 1, res, res) and fast.dtype == torch.float32
    assert (fast - dense).abs().max().item() <= 1e-4
    assert fast.min().item() >= 0.0 and fast.max().item() <= 1.0
    assert fast.sum().item() > 50  # something was drawn
    # the masked curve really is absent: drawing it alone adds ink where the masked image has none
    alone = torch.zeros(7, dtype=torch.bool)
    alone[3] = True
    only3 = rasterize_polylines(pts, res, width, curve_mask=alone)
    full = rasterize_polylines(pts, res, width)
    assert only3.sum() > 0
    assert (full - fast).abs().max() > 0.5


def test_gradients_match_dense_reference():
    res, width = 64, 3.0
    pts = _random_curves(V=2, C=5, S=10, res=res, seed=7, dtype=torch.float64)
    weight = torch.rand(2, 1, res, res, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    grads = []
    for fn in (rasterize_polylines, rasterize_polylines_dense):
        p = pts.clone().requires_grad_(True)
        (fn(p, res, width) * weight).sum().backward()
        grads.append(p.grad)
    assert grads[0].abs().max() > 1e-3
    torch.testing.assert_close(grads[0], grads[1], rtol=1e-6, atol=1e-8)


def test_gradcheck_small_case():
    # 2 curves x 5 samples at res 16, width 3: pixels fall in the 1-px ramp (1 < d < 2) around
    # both curves; the random, off-grid points keep pixels away from the kinks of the ramp.
    g = torch.Generator().manual_seed(3)
    base = torch.tensor([[[3.1, 4.3]], [[12.7, 3.4]]], dtype=torch.float64)  # (C, 1, 2)
    direc = torch.tensor([[[1.9, 1.6]], [[-1.1, 2.3]]], dtype=torch.float64)
    k = torch.arange(5, dtype=torch.float64).view(1, 5, 1)
    pts = (base + k * direc + 0.3 * torch.rand(2, 5, 2, generator=g, dtype=torch.float64)).unsqueeze(0)
    pts.requires_grad_(True)
    ink = rasterize_polylines(pts, 16, 3.0)
    ramp = ((ink > 1e-6) & (ink < 1 - 1e-6)).sum().item()
    assert ramp > 30
    assert torch.autograd.gradcheck(lambda p: rasterize_polylines(p, 16, 3.0), (pts,), eps=1e-6, atol=1e-5)


def test_gradcheck_dots_and_thin_strokes():
    # single-sample curves (dots: zero-length segments), and a width < 1 (no fully covered core).
    # (A zero-length segment *inside* a polyline is a genuine kink of the distance: not checked.)
    pts = torch.tensor([[[[5.3, 6.2]], [[9.6, 10.1]]]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda p: rasterize_polylines(p, 16, 4.0), (pts,), eps=1e-6, atol=1e-5)
    seg = torch.tensor([[[[4.2, 4.7], [6.1, 5.3], [9.4, 7.9]]]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda p: rasterize_polylines(p, 16, 0.7), (seg,), eps=1e-6, atol=1e-5)


# -------------------------------------------------------------------------------------- pixel level
def test_horizontal_line_lights_expected_rows():
    res, width = 32, 3.0
    # along the centre of row 10 (v = 10.5), columns 4.5 .. 27.5: core rows 9, 10, 11 at d <= 1
    pts = _line((4.5, 10.5), (27.5, 10.5), 9).view(1, 1, 9, 2)
    ink = rasterize_polylines(pts, res, width)[0, 0]
    inner = slice(6, 26)  # away from the round caps
    for row in (9, 10, 11):
        assert torch.all(ink[row, inner] > 0.999), row
    # rows 8 and 12 are at d = 2 = w/2 + 0.5: coverage exactly 0; everything else too
    others = torch.ones(res, dtype=torch.bool)
    others[9:12] = False
    assert ink[others].abs().max().item() < 1e-6
    # an off-centre line at v = 10.25: row centres 8.5 .. 12.5 are at d = 1.75, 0.75, 0.25, 1.25,
    # 2.25, so coverage = clamp(2 - d, 0, 1) = 0.25, 1, 1, 0.75, 0
    pts2 = _line((4.5, 10.25), (27.5, 10.25), 9).view(1, 1, 9, 2)
    ink2 = rasterize_polylines(pts2, res, width)[0, 0]
    expected = torch.tensor([0.25, 1.0, 1.0, 0.75, 0.0])
    torch.testing.assert_close(ink2[8:13, 16], expected, atol=1e-5, rtol=0)
    # far from the line: nothing
    assert ink2[20:, :].abs().max().item() == 0.0


@pytest.mark.parametrize("width", [1.3125, 3.0, 4.5])
def test_ink_area_over_length_is_width(width):
    res = 128
    p0, p1 = (20.3, 30.7), (100.9, 95.2)  # a slanted line, well inside the canvas
    length = math.dist(p0, p1)
    pts = _line(p0, p1, 40).view(1, 1, 40, 2)
    area = rasterize_polylines(pts, res, width).sum().item()
    # the two round caps add ~ pi (w/2)^2; remove them and compare with w * length
    strip = area - math.pi * (width / 2) ** 2
    assert strip / length == pytest.approx(width, rel=0.10)


def test_union_of_crossing_lines():
    res, width = 48, 3.0
    a = _line((5.0, 24.0), (43.0, 24.0), 12)
    b = _line((24.0, 5.0), (24.0, 43.0), 12)
    pts = torch.stack([a, b]).unsqueeze(0)
    ink = rasterize_polylines(pts, res, width)
    assert ink.max().item() <= 1.0 and ink.min().item() >= 0.0
    single = [rasterize_polylines(p.view(1, 1, 12, 2), res, width) for p in (a, b)]
    # union: 1 - (1 - a)(1 - b), so never below either curve alone and never the plain sum
    torch.testing.assert_close(ink, 1 - (1 - single[0]) * (1 - single[1]), atol=1e-6, rtol=0)
    assert ink[0, 0, 24, 24].item() == pytest.approx(1.0, abs=1e-6)


def test_self_overlap_is_not_double_counted():
    # a polyline that folds back on itself: its min-distance coverage equals the single pass
    res, width = 40, 3.0
    there = _line((5.0, 20.3), (35.0, 20.3), 8)
    fold = torch.cat([there, there.flip(0)[1:]]).view(1, 1, 15, 2)
    torch.testing.assert_close(rasterize_polylines(fold, res, width),
                               rasterize_polylines(there.view(1, 1, 8, 2), res, width), atol=1e-6, rtol=0)


def test_empty_mask_and_out_of_canvas_give_zeros():
    res = 32
    pts = _random_curves(V=2, C=4, S=8, res=res, seed=11)
    none = torch.zeros(4, dtype=torch.bool)
    p = pts.clone().requires_grad_(True)
    ink = rasterize_polylines(p, res, 3.0, curve_mask=none)
    assert ink.shape == (2, 1, res, res) and ink.abs().max().item() == 0.0
    ink.sum().backward()  # no crash, no gradient
    assert p.grad is None or p.grad.abs().max().item() == 0.0
    # far outside the canvas (also huge values, as from points behind a camera)
    far = torch.tensor([[[[-50.0, -50.0], [-40.0, -60.0]], [[1e8, 3e7], [2e8, -1e8]]]])
    assert rasterize_polylines(far, res, 3.0).abs().max().item() == 0.0
    # no curves at all
    assert rasterize_polylines(torch.zeros(1, 0, 5, 2), res, 3.0).abs().max().item() == 0.0


def test_long_segment_crossing_the_canvas_from_far_away():
    res, width = 32, 3.0
    pts = torch.tensor([[[[-1e6, 16.5], [1e6, 16.5]]]], dtype=torch.float64)
    ink = rasterize_polylines(pts, res, width)[0, 0]
    assert torch.all(ink[15:18] > 0.999)
    assert ink[:15].abs().max().item() == 0.0 and ink[18:].abs().max().item() == 0.0
    torch.testing.assert_close(ink, rasterize_polylines_dense(pts, res, width)[0, 0], atol=1e-6, rtol=0)


# ------------------------------------------------------------------------------------ optimisation
def test_gradient_moves_line_towards_target():
    res, width = 48, 3.0
    target = rasterize_polylines(_line((8.0, 24.0), (40.0, 24.0), 10).view(1, 1, 10, 2), res, width)
    pts = _line((8.0, 25.6), (40.0, 25.6), 10).view(1, 1, 10, 2).requires_grad_(True)
    opt = torch.optim.Adam([pts], lr=0.2)
    losses = []
    for _ in range(15):
        opt.zero_grad()
        loss = ((rasterize_polylines(pts, res, width) - target) ** 2).sum()
        loss.backward()
        losses.append(loss.item())
        opt.step()
    assert losses[-1] < 0.3 * losses[0]
    assert abs(pts.detach()[..., 1].mean().item() - 24.0) < 0.5  # moved up towards v = 24


# ------------------------------------------------------------------------------------- small API
def test_width_and_samples_helpers():
    assert stroke_width_px(512) == pytest.approx(3.0)
    assert stroke_width_px(224) == pytest.approx(1.3125)
    assert stroke_width_px(256, 4.0) == pytest.approx(2.0)
    assert recommended_samples(224) == 24
    assert recommended_samples(512) == 53
    assert recommended_samples(16) == 8


def test_input_checks():
    pts = torch.zeros(1, 2, 4, 2)
    with pytest.raises(ValueError):
        rasterize_polylines(torch.zeros(2, 4, 2), 16, 3.0)
    with pytest.raises(ValueError):
        rasterize_polylines(torch.zeros(1, 2, 4, 3), 16, 3.0)
    with pytest.raises(TypeError):
        rasterize_polylines(torch.zeros(1, 2, 4, 2, dtype=torch.int64), 16, 3.0)
    with pytest.raises(ValueError):
        rasterize_polylines(pts, 0, 3.0)
    with pytest.raises(ValueError):
        rasterize_polylines(pts, 16, -1.0)
    with pytest.raises(ValueError):
        rasterize_polylines(torch.full((1, 2, 4, 2), float("nan")), 16, 3.0)
    with pytest.raises(ValueError):
        rasterize_polylines(pts, 16, 3.0, curve_mask=torch.ones(3, dtype=torch.bool))
    with pytest.raises(TypeError):
        rasterize_polylines(pts, 16, 3.0, curve_mask=torch.ones(2))
