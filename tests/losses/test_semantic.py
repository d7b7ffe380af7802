"""Semantic / localized keypoint loss: keypoints, weight maps, paired augmentations, LPIPS, descent."""

from __future__ import annotations

import json
import math

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.geometry.cameras import Camera, project
from pipeline.errors import UserError
from pipeline.keypoints.files import load_keypoints
from pipeline.keypoints.maps import keypoint_weight_maps, project_keypoints
from pipeline.losses.augment import _CORNERS, _INWARD, aug_grid, sample_aug_params, warp
from pipeline.losses.semantic import SemanticLoss, layer_weight_maps
from pipeline.geometry.frame import Frame


@pytest.fixture(scope="module")
def rn101():
    from pipeline.models.clip import random_clip_encoder
    return random_clip_encoder("RN101", seed=0)


# --------------------------------------------------------------------------------------------------
# A tiny stand-in encoder (same interface as ClipEncoder) for the loss mechanics.
# --------------------------------------------------------------------------------------------------
class FakeEncoder(nn.Module):
    name = "fake"
    label = "fake encoder"
    is_random = True
    layer_names = ["full", "half", "quarter"]

    def __init__(self, res: int = 32) -> None:
        super().__init__()
        self.input_res = res
        self.register_buffer("mean", torch.full((1, 3, 1, 1), 0.5))
        self.register_buffer("std", torch.full((1, 3, 1, 1), 0.25))
        self.seen: list[torch.Tensor] = []

    @property
    def device(self):
        return self.mean.device

    def normalize(self, rgb):
        return (rgb - self.mean) / self.std

    def forward(self, x):
        self.seen.append(x.detach().clone())
        acts = [x, F.avg_pool2d(x, 2), F.avg_pool2d(x, 4)]
        return acts, F.avg_pool2d(x, 8).flatten(1)


def _pattern(res: int = 64) -> torch.Tensor:
    """(1, 1, res, res) smooth pattern in [0, 1] with minimum 0."""
    c = (torch.arange(res) + 0.5) / res
    y, x = torch.meshgrid(c, c, indexing="ij")
    p = 0.5 + 0.5 * torch.sin(9 * x + 2) * torch.cos(7 * y - 1)
    p = (p - p.min()) / (p.max() - p.min())
    return p[None, None]


def _stroke_target(res: int) -> torch.Tensor:
    t = torch.ones(1, 3, res, res)
    a, b = res // 4, 3 * res // 4
    t[:, :, res // 3: res // 3 + max(2, res // 40), a:b] = 0.0
    t[:, :, a:b, res // 2: res // 2 + max(2, res // 40)] = 0.0
    return t


# --------------------------------------------------------------------------------------------------
# Keypoint files
# --------------------------------------------------------------------------------------------------
def test_load_keypoints_normalises(tmp_path):
    f = tmp_path / "kp.json"
    f.write_text(json.dumps([[1, 2, 3], [4.0, 5.0, 6.0]]))
    kp = load_keypoints(f, Frame((1.0, 1.0, 1.0), 2.0))
    assert kp.dtype == torch.float32 and kp.shape == (2, 3)
    assert torch.allclose(kp, torch.tensor([[0.0, 0.5, 1.0], [1.5, 2.0, 2.5]]))


@pytest.mark.parametrize("content, needle", [
    (None, "not found"),
    ("[[1, 2, 3], [4, 5", "not valid JSON"),
    ('{"points": [[1, 2, 3]]}', "JSON list"),
    ("[[1, 2], [3, 4]]", "entry 0"),
    ('[[1, 2, 3], ["a", 2, 3]]', "entry 1"),
    ("[[1, 2, 3], [NaN, 0, 0]]", "not finite"),
    ("[[true, 2, 3]]", "entry 0"),
])
def test_load_keypoints_errors(tmp_path, content, needle):
    f = tmp_path / "kp.json"
    if content is not None:
        f.write_text(content)
    with pytest.raises(UserError) as e:
        load_keypoints(f, Frame((0, 0, 0), 1.0))
    msg = str(e.value)
    assert needle in msg and "\n" not in msg and str(f) in msg


# --------------------------------------------------------------------------------------------------
# Weight maps
# --------------------------------------------------------------------------------------------------
def test_weight_map_peak_at_projected_keypoint():
    cams = [Camera(10.0, 30.0, res=96), Camera(0.0, 200.0, res=96)]
    kp = torch.tensor([[0.2, 0.3, -0.1]])
    res = 64  # map resolution differs from the camera's on purpose
    m = keypoint_weight_maps(kp, cams, None, sigma=0.05, base=1.0, res=res)
    assert m.shape == (2, 1, res, res)
    uv, _ = project(kp, cams)
    for v in range(2):
        u_px, v_px = (uv[v, 0] / 96 * res).tolist()
        i, j = divmod(int(m[v, 0].argmax()), res)
        assert abs((j + 0.5) - u_px) <= 1.0 and abs((i + 0.5) - v_px) <= 1.0
        assert 1.9 < float(m[v].max()) <= 2.0 + 1e-6      # base 1 + a Gaussian of height 1
        assert float(m[v].min()) == pytest.approx(1.0, abs=1e-3)


def test_weight_map_sigma_in_normalised_units():
    cam = [Camera(0.0, 0.0, res=64)]
    m = keypoint_weight_maps(torch.zeros(1, 3), cam, None, sigma=0.1, base=0.0, res=200)
    row = m[0, 0, 100]                                   # through the centre (0.5, 0.5 + 0.0025)
    x = (torch.arange(200) + 0.5) / 200
    expect = torch.exp(-((x - 0.5) ** 2 + 0.0025 ** 2) / (2 * 0.1 ** 2))
    assert torch.allclose(row, expect, atol=1e-5)


def test_occluded_keypoint_contributes_nothing():
    cams = [Camera(0.0, 0.0, res=64), Camera(0.0, 90.0, res=64)]
    kp = torch.zeros(1, 3)                               # the origin: depth 2.2 in both views
    depths = torch.full((2, 48, 48), float("inf"))
    depths[1] = 1.5                                      # a surface in front of it in view 1
    m = keypoint_weight_maps(kp, cams, depths, sigma=0.1, base=1.0, res=32)
    assert float(m[0].max()) > 1.9
    assert torch.equal(m[1], torch.ones(1, 32, 32))
    # on the surface (within the tolerance) it is visible; clearly behind it is not
    _, vis = project_keypoints(kp, cams[:1], torch.full((1, 8, 8), 2.19), depth_tol=0.02)
    assert bool(vis[0, 0])
    _, vis = project_keypoints(kp, cams[:1], torch.full((1, 8, 8), 2.1), depth_tol=0.02)
    assert not bool(vis[0, 0])


def test_no_keypoints_is_constant_base():
    cams = [Camera(0.0, 0.0, res=32)]
    for kp in (None, torch.zeros(0, 3)):
        m = keypoint_weight_maps(kp, cams, None, base=0.7, res=16)
        assert torch.equal(m, torch.full((1, 1, 16, 16), 0.7))


def test_layer_maps_have_layer_sizes(rn101):
    x = torch.zeros(1, 3, 224, 224)
    with torch.no_grad():
        acts, _ = rn101(rn101.normalize(x))
    m = keypoint_weight_maps(torch.zeros(1, 3), [Camera(0.0, 0.0, res=224)], None, res=224)
    maps = layer_weight_maps(m, [a.shape[-2:] for a in acts])
    for a, w in zip(acts, maps):
        assert w.shape == (1, 1, *a.shape[-2:])
    # the peak stays at the centre at every scale
    for w in maps:
        h = w.shape[-1]
        i, j = divmod(int(w[0, 0].argmax()), h)
        assert abs(i + 0.5 - h / 2) <= 1 and abs(j + 0.5 - h / 2) <= 1


# --------------------------------------------------------------------------------------------------
# Paired augmentations
# --------------------------------------------------------------------------------------------------
def test_same_warp_reaches_curve_target_and_weight_map():
    P = _pattern(64)
    loss = SemanticLoss(FakeEncoder(32), P.expand(1, 3, 64, 64).clone(), layer_weights=(0, 1, 1),
                          num_augs=4, weight_maps=P.clone(), seed=3)
    ink = (1.0 - P).requires_grad_(True)
    out = loss.augment(ink, torch.tensor([0]))
    cur, tgt, w = out["curve"], out["target"], out["weight"]
    assert cur.shape == (4, 3, 32, 32) and tgt.shape == (4, 3, 32, 32) and w.shape == (4, 1, 32, 32)
    assert torch.allclose(cur, tgt, atol=1e-6)
    assert torch.allclose(cur[:, :1], w, atol=1e-6)
    # it is a real, varying warp, not the identity
    plain = F.interpolate(P, size=(32, 32), mode="bilinear", antialias=True, align_corners=False)
    assert (cur[:, :1] - plain).abs().amax(dim=(1, 2, 3)).min() > 0.05
    assert (cur[0] - cur[1]).abs().max() > 0.05
    # differentiable w.r.t. the curve render
    cur.sum().backward()
    assert ink.grad is not None and torch.isfinite(ink.grad).all() and ink.grad.abs().sum() > 0


def test_weight_map_fill_keeps_constant_base():
    loss = SemanticLoss(FakeEncoder(32), torch.ones(1, 3, 40, 40), layer_weights=(0, 1, 1), num_augs=3,
                          weight_maps=torch.full((1, 1, 40, 40), 1.0))
    w = loss.augment(torch.zeros(1, 1, 40, 40), [0])["weight"]
    assert torch.allclose(w, torch.ones_like(w), atol=1e-6)


def test_crop_is_exactly_80_percent_area_and_square():
    params = torch.zeros(1, 10)
    params[0, 8:] = torch.tensor([0.03, 0.07])
    R = 50
    g = aug_grid(params, R)
    side = math.sqrt(0.8)
    # pixel centres span side * (R - 1) / R of the image in normalised [0, 1] units
    span = (g[0, :, :, 0].amax() - g[0, :, :, 0].amin()) / 2
    span_y = (g[0, :, :, 1].amax() - g[0, :, :, 1].amin()) / 2
    assert float(span) == pytest.approx(side * (R - 1) / R, abs=1e-5)
    assert float(span_y) == pytest.approx(side * (R - 1) / R, abs=1e-5)
    first = (g[0, 0, 0] + 1) / 2                         # top-left output pixel centre, (x, y)
    assert torch.allclose(first, torch.tensor([0.03, 0.07]) + side * 0.5 / R, atol=1e-6)


def test_perspective_matches_torchvision_inside_the_image():
    import torchvision.transforms.v2.functional as TF
    W = 64
    c = torch.linspace(0, 1, W)
    y, x = torch.meshgrid(c, c, indexing="ij")
    img = (0.5 + 0.5 * torch.sin(6 * x) * torch.cos(4 * y)).expand(1, 3, W, W).contiguous()
    d = torch.tensor([[0.1, 0.05, 0.2, 0.1, 0.15, 0.2, 0.05, 0.12]])
    mine = warp(img, aug_grid(torch.cat([d, torch.zeros(1, 2)], 1), W, crop_scale=1.0))
    end = (_CORNERS + d.view(4, 2).double() * _INWARD) * W
    ref = TF.perspective(img, [[0, 0], [W, 0], [W, W], [0, W]], end.tolist(),
                         interpolation=TF.InterpolationMode.BILINEAR, fill=0)
    inside = (mine[0, 0] > 0.02) & (ref[0, 0] > 0.02)
    inner = -F.max_pool2d(-inside.float()[None, None], 5, 1, 2)[0, 0] > 0.5
    assert inner.sum() > W * W / 3
    assert (mine - ref).abs()[0, 0][inner].max() < 1e-4


def test_augmentation_parameter_ranges():
    p = sample_aug_params(2000, torch.Generator().manual_seed(0))
    assert p.shape == (2000, 10)
    assert float(p[:, :8].min()) >= 0 and float(p[:, :8].max()) <= 0.25
    assert float(p[:, :8].max()) > 0.24
    assert float(p[:, 8:].min()) >= 0 and float(p[:, 8:].max()) <= 1 - math.sqrt(0.8)


# --------------------------------------------------------------------------------------------------
# Loss mechanics (fake encoder)
# --------------------------------------------------------------------------------------------------
def test_generator_state_gives_exact_resume():
    tgt = _stroke_target(48)
    loss = SemanticLoss(FakeEncoder(32), tgt, layer_weights=(0, 1, 1), num_augs=4, seed=5)
    ink = torch.rand(1, 1, 48, 48, generator=torch.Generator().manual_seed(1))
    state = loss.state_dict()
    a, _ = loss(ink, torch.tensor([0]))
    b, _ = loss(ink, torch.tensor([0]))
    assert float(a) != float(b)                          # fresh augmentations every call
    loss.load_state_dict(state)
    c, _ = loss(ink, torch.tensor([0]))
    assert float(c) == float(a)


def test_weight_multiplies_difference_before_squaring_and_fc_by_mean():
    tgt = _stroke_target(48)
    ink = torch.rand(1, 1, 48, 48, generator=torch.Generator().manual_seed(2))
    kw = dict(layer_weights=(0, 1, 1), num_augs=3, fc_weight=2.0, fc_distance="mse", seed=9)
    _, plain = SemanticLoss(FakeEncoder(32), tgt, **kw)(ink, [0])
    _, weighted = SemanticLoss(FakeEncoder(32), tgt, weight_maps=torch.full((1, 1, 48, 48), 3.0), **kw)(ink, [0])
    assert weighted["sem_conv"] == pytest.approx(9.0 * plain["sem_conv"], rel=1e-4)
    assert weighted["sem_fc"] == pytest.approx(3.0 * plain["sem_fc"], rel=1e-4)


@pytest.mark.parametrize("dist", ["cosine", "mse"])
def test_fc_distances(dist):
    tgt = _stroke_target(32)
    ink = torch.rand(1, 1, 32, 32, generator=torch.Generator().manual_seed(4))
    enc = FakeEncoder(32)
    loss = SemanticLoss(enc, tgt, layer_weights=(0, 0, 0), num_augs=0, fc_weight=1.0, fc_distance=dist)
    total, info = loss(ink, [0])
    ex = F.avg_pool2d(enc.normalize((1 - ink).expand(1, 3, 32, 32)), 8).flatten(1)
    ey = F.avg_pool2d(enc.normalize(tgt), 8).flatten(1)
    want = 1 - F.cosine_similarity(ex, ey).mean() if dist == "cosine" else (ex - ey).pow(2).mean()
    assert info["sem_fc"] == pytest.approx(float(want), rel=1e-5)
    assert float(total) == pytest.approx(float(want), rel=1e-5)
    with pytest.raises(ValueError, match="fc_distance"):
        SemanticLoss(enc, tgt, layer_weights=(0, 0, 0), fc_distance="l1")


def test_cached_targets_match_fresh_ones():
    tgt = torch.cat([_stroke_target(48), 1 - _stroke_target(48)])
    ink = torch.rand(2, 1, 48, 48, generator=torch.Generator().manual_seed(3))
    loss = SemanticLoss(FakeEncoder(32), tgt, layer_weights=(0, 1, 1), num_augs=2, cache_targets=True)
    a, ia = loss(ink, [1, 0])                            # computes and caches both views
    assert len(loss._cache) == 2
    b, ib = loss(ink, [1, 0])                            # served from the cache
    assert ia == ib
    # the same fixed pool without caching gives the same value
    loss._cache.clear()
    loss._cache_bytes = 0
    c, ic = loss(ink, [1, 0])
    assert ic == ia
    loss._cache.clear()
    loss._cache_bytes = 0
    loss(ink, [0, 0])                                    # a repeated view is computed and stored once
    assert list(loss._cache) == [0] and loss._cache_bytes == loss._cache[0]["bytes"]


def test_lpips_term_paired_inputs_in_range():
    from pipeline.models.lpips import build_lpips
    lp = build_lpips("vgg-random")
    seen = []

    class Spy(nn.Module):
        def forward(self, a, b):
            seen.append((a.detach().clone(), b.detach().clone()))
            return lp(a, b)

    tgt = _stroke_target(64)
    loss = SemanticLoss(FakeEncoder(32), tgt, layer_weights=(0, 1, 1), num_augs=2, lpips_weight=0.5,
                          lpips_model=Spy(), lpips_res=64, seed=1)
    same = (1 - tgt[:, :1]).clone()
    _, info = loss(same, [0])
    a, b = seen[-1]
    assert a.shape == (3, 3, 64, 64)                     # 1 un-augmented + 2 augmented pairs
    assert float(a.min()) >= -1 - 1e-6 and float(a.max()) <= 1 + 1e-6 and float(a.min()) < -0.5
    assert torch.allclose(a, b, atol=1e-5)              # identical drawing -> identical, aligned inputs
    assert info["lpips"] == pytest.approx(0.0, abs=1e-6)
    ink = torch.zeros(1, 1, 64, 64, requires_grad=True)
    total, info = loss(ink, [0])
    assert info["lpips"] > 0
    total.backward()
    assert ink.grad.abs().sum() > 0
    assert all(not p.requires_grad for p in lp.parameters())


# --------------------------------------------------------------------------------------------------
# Descent with a real (random-weight) CLIP architecture
# --------------------------------------------------------------------------------------------------
def test_loss_decreases_with_clip_random(rn101):
    torch.manual_seed(0)
    tgt = _stroke_target(224)
    loss = SemanticLoss(rn101, tgt, num_augs=2, fc_weight=0.1, seed=0)
    logit = torch.full((1, 1, 224, 224), -3.0, requires_grad=True)
    opt = torch.optim.Adam([logit], lr=0.2)
    probe = loss.state_dict()

    def value():
        loss.load_state_dict(probe)                       # the same augmentations for both probes
        with torch.no_grad():
            return float(loss(torch.sigmoid(logit), [0])[0])

    before = value()
    loss.load_state_dict({"generator": torch.Generator().manual_seed(123).get_state()})
    for _ in range(4):
        total, _ = loss(torch.sigmoid(logit), [0])
        opt.zero_grad()
        total.backward()
        opt.step()
    after = value()
    assert after < 0.9 * before
