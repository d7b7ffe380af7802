"""The CUDA path (skipped without CUDA; ``make gpu-check`` runs it): one optimisation step on CUDA matches the
CPU step, for the line loss and the CLIP semantic loss; the rasterizer, the neural SDF and keypoint
back-projection agree across devices."""

from __future__ import annotations

import numpy as np
import pytest
import torch

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")

from pipeline.config import StageConfig  # noqa: E402
from pipeline.geometry.cameras import make_camera, project  # noqa: E402
from pipeline.geometry.curves import evaluate, random_walk_curves  # noqa: E402
from pipeline.optimize.loop import StageInputs, optimize_stage  # noqa: E402
from pipeline.raster import rasterize_polylines  # noqa: E402

CUDA = torch.device("cuda")


@pytest.fixture(autouse=True)
def _no_tf32():
    """Full fp32 matmuls and convolutions on CUDA, so CPU and CUDA steps compare at fp32 rounding."""
    old = torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32
    torch.backends.cuda.matmul.allow_tf32 = torch.backends.cudnn.allow_tf32 = False
    yield
    torch.backends.cuda.matmul.allow_tf32, torch.backends.cudnn.allow_tf32 = old


def _scene(res=64, n_views=4):
    cams = [make_camera(15.0, 90.0 * i, res=res) for i in range(n_views)]
    g = torch.Generator().manual_seed(0)
    truth = random_walk_curves(torch.randn(4, 3, generator=g) * 0.3, 0.15, g)
    with torch.no_grad():
        targets = rasterize_polylines(project(evaluate(truth, 24), cams)[0], res, 1.5)
    init = truth + 0.05 * torch.randn(truth.shape, generator=g)
    return cams, targets, init, np.random.default_rng(0).normal(size=(300, 3)) * 0.3


def _cfg(**kw):
    base = dict(iterations=1, lr=1e-3, val_every=1, checkpoint_every=1, n_val_views=2, samples_per_curve=24,
                w_adherence=0.0, views_per_iter=2)
    base.update(kw)
    return StageConfig(**base)


def test_rasterizer_forward_and_backward_match_the_cpu():
    cams, _, init, _ = _scene()
    uv = project(evaluate(init, 32), cams)[0].detach()
    out = []
    for dev in ("cpu", CUDA):
        x = uv.to(dev).requires_grad_(True)
        ink = rasterize_polylines(x, 64, 1.5)
        (ink * torch.linspace(0, 1, 64, device=dev)).sum().backward()
        out.append((ink.cpu(), x.grad.cpu()))
    assert torch.allclose(out[0][0], out[1][0], atol=1e-5)
    assert torch.allclose(out[0][1], out[1][1], atol=1e-4, rtol=1e-4)


def test_one_line_loss_step_on_cuda_matches_the_cpu_step():
    from pipeline.losses.line import LineLoss

    cams, targets, init, pts = _scene()
    cpu, gpu = (optimize_stage(StageInputs(cams, LineLoss(targets, levels=4, w_chamfer=10.0).to(dev), init, pts,
                                           width=1.5, device=dev), _cfg(), seed=0, show_bar=False)
                for dev in ("cpu", CUDA))
    assert gpu.curves.device.type == "cpu"
    assert torch.allclose(cpu.curves, gpu.curves, atol=1e-5)
    assert abs(cpu.best_val - gpu.best_val) < 1e-4


def test_one_semantic_step_on_cuda_matches_the_cpu_step():
    from pipeline.losses.semantic import SemanticLoss
    from pipeline.models.clip import random_clip_encoder

    cams, targets, init, pts = _scene(res=96, n_views=2)
    rgb = (1.0 - targets).expand(-1, 3, -1, -1).contiguous()
    out = []
    for dev in ("cpu", CUDA):
        loss = SemanticLoss(random_clip_encoder("RN50", seed=0, device=dev, half=False), rgb, num_augs=2, seed=0)
        out.append(optimize_stage(StageInputs(cams, loss, init, pts, width=1.5, device=dev), _cfg(views_per_iter=1),
                                  seed=0, show_bar=False))
    cpu, gpu = out
    assert torch.allclose(cpu.curves, gpu.curves, atol=1e-4)
    assert abs(cpu.best_val - gpu.best_val) < 1e-3 * max(1.0, abs(cpu.best_val))


def test_half_precision_clip_runs_and_stays_close():
    from pipeline.models.clip import random_clip_encoder

    x = torch.rand(2, 3, 224, 224, device=CUDA)
    full = random_clip_encoder("RN50", seed=0, device=CUDA, half=False)
    half = random_clip_encoder("RN50", seed=0, device=CUDA, half=True)
    (_, ea), (b, eb) = full(full.normalize(x)), half(half.normalize(x))
    assert b[3].dtype == torch.float32 and torch.isfinite(eb).all()
    assert torch.nn.functional.cosine_similarity(ea, eb).min() > 0.99
    # the gradient a curve render gets through fp16 (the semantic loss's mean over ~1M activations makes
    # each upstream gradient tiny: it must not underflow to zero)
    y = torch.rand(2, 3, 224, 224, device=CUDA)
    grads = []
    for enc in (full, half):
        xx = x.clone().requires_grad_(True)
        acts_x, _ = enc(enc.normalize(xx))
        with torch.no_grad():
            acts_y, _ = enc(enc.normalize(y))
        sum((acts_x[i] - acts_y[i]).pow(2).mean() for i in (2, 3)).backward()
        grads.append(xx.grad.flatten())
    assert grads[1].abs().max() > 0
    assert torch.nn.functional.cosine_similarity(grads[0], grads[1], dim=0) > 0.9


def test_neural_sdf_fits_and_runs_on_cuda(tmp_path):
    import trimesh

    from pipeline.geometry.distance import MeshDistance, NeuralDistance
    from pipeline.models.sdf import fit_sdf, load_sdf, save_sdf

    m = trimesh.creation.icosphere(subdivisions=3, radius=0.8)
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    model, meta = fit_sdf(V, F, MeshDistance(V, F), n_features=16, scale=1.0, hidden=32, layers=2, steps=300,
                          batch=1024, lr=5e-3, train_points=20000, eval_points=2000, device=CUDA)
    assert meta["device"] == CUDA.type and meta["fit_error"] < 0.01
    save_sdf(tmp_path / "m.pt", model)
    nd = NeuralDistance(load_sdf(tmp_path / "m.pt", CUDA))
    p = torch.rand(10, 3, device=CUDA, requires_grad=True)
    d = nd(p)
    assert d.device.type == CUDA.type
    d.sum().backward()
    assert p.grad.device.type == CUDA.type


def test_backprojection_matches_the_cpu():
    from pipeline.keypoints.detect import backproject

    g = torch.Generator().manual_seed(0)
    fm = torch.rand(3, 8, 6, 6, generator=g)
    p = torch.rand(3, 50, 2, generator=g)
    vis = torch.rand(3, 50, generator=g) > 0.3
    a, ca = backproject([([0, 1, 2], fm)], p, vis)
    b, cb = backproject([([0, 1, 2], fm.to(CUDA))], p, vis)
    assert torch.equal(ca, cb) and torch.allclose(a, b.cpu(), atol=1e-6)
