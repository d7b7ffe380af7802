import numpy as np
import torch
import trimesh

from pipeline.geometry.distance import MeshDistance


def _box():
    m = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    return m, MeshDistance(m.vertices, m.faces)


def test_distance_matches_trimesh():
    m, md = _box()
    q = np.random.default_rng(0).uniform(-1, 1, size=(300, 3))
    _, ref, _ = trimesh.proximity.closest_point(m, q)
    d = md(torch.tensor(q)).numpy()
    assert np.allclose(d, ref, atol=1e-5)


def test_analytic_gradient_matches_finite_differences():
    m, md = _box()
    q = torch.tensor([[0.9, 0.2, 0.1], [0.1, -0.3, 0.35], [0.7, 0.8, -0.9]], dtype=torch.float64, requires_grad=True)
    d = md(q)
    (g,) = torch.autograd.grad(d.sum(), q)
    eps = 1e-4
    fd = np.zeros((3, 3))
    base = q.detach().numpy()
    for i in range(3):
        for k in range(3):
            a, b = base.copy(), base.copy()
            a[i, k] += eps
            b[i, k] -= eps
            fd[i, k] = (md.distance(a)[i] - md.distance(b)[i]) / (2 * eps)
    assert np.allclose(g.numpy(), fd, atol=2e-3)


def test_descending_distance_reaches_the_surface():
    _, md = _box()
    p = torch.tensor([[1.2, 0.9, -0.7]], requires_grad=True)
    opt = torch.optim.SGD([p], lr=0.02)
    for _ in range(100):
        opt.zero_grad()
        md(p).sum().backward()
        opt.step()
    assert float(md(p.detach())) < 0.03
