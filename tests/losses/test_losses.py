import pytest
import torch

from pipeline.losses.line import LineLoss, gaussian_pyramid
from pipeline.losses.regularizers import length_prior, ndc_loss
from pipeline.raster import rasterize_polylines


def _line(y, res=64, x0=10.0, x1=54.0, n=12):
    xs = torch.linspace(x0, x1, n)
    return torch.stack([xs, torch.full_like(xs, y)], dim=-1)[None, None]  # (1, 1, n, 2)


def test_pyramid_shapes_and_mass():
    x = torch.rand(2, 1, 64, 64)
    pyr = gaussian_pyramid(x, 5)
    assert [p.shape[-1] for p in pyr] == [64, 32, 16, 8, 4]
    # binomial blur preserves the mean (replicate padding, interior mass)
    assert abs(float(pyr[1].mean()) - float(x.mean())) < 0.05


def test_far_curve_still_gets_gradient_and_moves_toward_target():
    res = 64
    target = rasterize_polylines(_line(12.0), res, 1.5)
    loss = LineLoss(target, levels=5, w_pyramid=1.0, w_chamfer=0.0)
    y = torch.tensor(44.3, requires_grad=True)   # 32 px away: no overlap at full resolution
    opt = torch.optim.Adam([y], lr=1.0)
    for _ in range(80):
        opt.zero_grad()
        pts = _line(0.0) + torch.stack([torch.zeros(()), y])
        ink = rasterize_polylines(pts, res, 1.5)
        val, parts = loss(ink, torch.tensor([0]))
        val.backward()
        assert y.grad is not None and torch.isfinite(y.grad)
        opt.step()
    assert abs(float(y.detach()) - 12.0) < 1.0


def test_pyramid_term_does_not_reward_less_ink():
    res = 64
    target = rasterize_polylines(_line(12.0), res, 1.5)
    loss = LineLoss(target, levels=5, w_pyramid=1.0, w_chamfer=0.0)
    far = rasterize_polylines(_line(50.3), res, 1.5)
    empty = torch.zeros_like(far)
    assert float(loss(far, torch.tensor([0]))[0]) <= float(loss(empty, torch.tensor([0]))[0]) + 1e-6
    assert float(loss(target, torch.tensor([0]))[0]) < 1e-6


def test_chamfer_terms_zero_on_target_and_positive_off():
    res = 64
    pts = _line(20.0, n=40)
    target = rasterize_polylines(pts, res, 2.0)
    loss = LineLoss(target, levels=4, w_pyramid=0.0, w_chamfer=1.0)
    v0, p0 = loss(target, torch.tensor([0]), pts[:, 0])
    v1, p1 = loss(target, torch.tensor([0]), pts[:, 0] + torch.tensor([0.0, 10.0]))
    assert p0["chamfer_t2c"] < 1e-3 and p0["chamfer_c2t"] < 0.02
    assert p1["chamfer_t2c"] > 10 * max(p0["chamfer_t2c"], 1e-6)
    assert float(v1) > float(v0)


def test_ndc_loss():
    uv = torch.tensor([[10.0, 10.0], [70.0, 32.0], [-6.4, 0.0]])
    # res 64: (70-64)/64 = 0.09375 and 6.4/64 = 0.1 outside, mean over 3 points
    assert abs(float(ndc_loss(uv, 64)) - (0.09375 + 0.1) / 3) < 1e-6


def test_length_prior():
    assert abs(float(length_prior(torch.tensor([0.5, 0.02]), 0.1)) - 0.04) < 1e-7


def test_blur_down_equals_binomial_convolution_subsampled():
    import torch.nn.functional as F

    from pipeline.losses.line import _blur_down

    x = torch.rand(2, 1, 20, 17, dtype=torch.float64)
    k = torch.tensor([1.0, 4, 6, 4, 1], dtype=torch.float64) / 16
    ref = F.conv2d(F.pad(x, (2, 2, 2, 2)), (k[:, None] * k[None])[None, None])[..., ::2, ::2]
    assert torch.allclose(_blur_down(x), ref, atol=1e-12)


def _full_blur_then_subsample(x: torch.Tensor) -> torch.Tensor:
    """The pyramid step as it was first written: the blur at every pixel, then every second one kept."""
    import torch.nn.functional as F

    H, W = x.shape[-2:]
    p = F.pad(x, (2, 2, 0, 0))
    x = (p[..., 0:W] + p[..., 4:W + 4] + 4.0 * (p[..., 1:W + 1] + p[..., 3:W + 3]) + 6.0 * p[..., 2:W + 2]) / 16.0
    p = F.pad(x, (0, 0, 2, 2))
    return ((p[..., 0:H, :] + p[..., 4:H + 4, :] + 4.0 * (p[..., 1:H + 1, :] + p[..., 3:H + 3, :])
             + 6.0 * p[..., 2:H + 2, :]) / 16.0)[..., ::2, ::2]


@pytest.mark.parametrize("shape", [(4, 1, 224, 224), (2, 1, 37, 20), (1, 1, 5, 9)])
def test_blur_down_backward_is_bitwise_autograd(shape):
    """The hand-written backward gives the very bits autograd gives through the full blur (float32): the
    speed-up changes no optimisation result."""
    from pipeline.losses.line import _BlurDown

    g = torch.Generator().manual_seed(shape[2])
    x = torch.randn(*shape, generator=g, requires_grad=True)
    y_ref = _full_blur_then_subsample(x)
    w = torch.randn(y_ref.shape, generator=g)
    (y_ref * w).sum().backward()
    g_ref, x.grad = x.grad.clone(), None
    y = _BlurDown.apply(x)
    (y * w).sum().backward()
    assert torch.equal(y, y_ref) and torch.equal(x.grad, g_ref)


def test_blur_down_gradcheck():
    from pipeline.losses.line import _BlurDown

    x = torch.rand(2, 1, 9, 8, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(_BlurDown.apply, (x,))


def test_line_loss_gradcheck_pyramid():
    target = torch.zeros(1, 1, 16, 16, dtype=torch.float64)
    target[0, 0, 5, 3:12] = 1.0
    loss = LineLoss(target, levels=3, w_pyramid=1.0, w_chamfer=0.0)
    ink = torch.rand(1, 1, 16, 16, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda z: loss(z, torch.tensor([0]))[0], (ink,))


def test_bending_prior_zero_on_even_line_positive_on_hook():
    from pipeline.losses.regularizers import bending_prior

    line = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]]])
    hook = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]]])
    assert float(bending_prior(line)) == 0.0
    assert float(bending_prior(hook)) > 0.5
