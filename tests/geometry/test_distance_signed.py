"""Signed or unsigned distance, decided after welding vertices by position (spot is closed once its texture
seams are welded; an open mesh gets an unsigned field), the exact distances' gradients, the backends."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from conftest import shared_mesh

from pipeline.geometry.distance import (MeshDistance, NeuralDistance, distance_kind, resolve_backend,
                                        signed_distance, unsigned_distance, weld_by_position)


def _loaded(name: str):
    from pipeline.geometry.cameras import normalization
    from pipeline.mesh.load import load_mesh

    m = load_mesh(shared_mesh(name))
    V = np.asarray(m.vertices, dtype=np.float64)
    c, s = normalization(V)
    return (V - c) / s, np.asarray(m.faces, dtype=np.int64)


def test_spot_is_signed_once_welded_by_position():
    from pipeline.mesh.topology import topology_stats

    V, F = _loaded("spot")
    assert topology_stats(len(V), F)["boundary_edges"] > 0, "as loaded, the texture seams split spot's vertices"
    kind, info = distance_kind(V, F)
    assert kind == "signed" and info["boundary_edges"] == 0 and info["welded_vertices"] < len(V)
    md = MeshDistance(V, F)
    assert md.kind == "signed"
    d = md.field(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.5]]))  # the body's centre is inside, far is outside
    assert d[0] < 0 < d[1]


def test_an_open_mesh_is_unsigned():
    V, F = _loaded("vase")
    kind, info = distance_kind(V, F)
    assert kind == "unsigned" and info["boundary_edges"] > 0
    md = MeshDistance(V, F)
    q = np.random.default_rng(0).uniform(-1, 1, (200, 3))
    assert np.allclose(md.field(q), md.distance(q)) and (md.field(q) >= 0).all()


def test_weld_by_position_merges_duplicates_only():
    m = trimesh.creation.box()
    F = np.asarray(m.faces).copy()
    V = np.concatenate([m.vertices, m.vertices[F[0]]])  # face 0 on its own copies of its corners (a seam)
    F[0] = [8, 9, 10]
    assert distance_kind(V, F)[1]["welded_vertices"] == 8
    vw, fw = weld_by_position(V, F)
    assert len(vw) == 8 and np.allclose(vw[fw], V[F])


def _box():
    m = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    return MeshDistance(m.vertices, m.faces)


def test_signed_distance_of_a_box():
    md = _box()
    assert md.kind == "signed"
    q = np.array([[0.0, 0.0, 0.0], [0.4, 0.0, 0.0], [0.9, 0.0, 0.0], [0.9, 0.8, 0.0]])
    want = np.array([-0.5, -0.1, 0.4, np.hypot(0.4, 0.3)])
    assert np.allclose(md.signed(q), want, atol=1e-5)


@pytest.mark.parametrize("fn", [unsigned_distance, signed_distance])
def test_exact_distance_gradient_passes_gradcheck(fn):
    md = _box()
    # inside and outside points away from the medial axis and the box edges (where d is smooth)
    q = torch.tensor([[0.3, 0.05, 0.1], [0.9, 0.2, 0.1], [-0.1, -0.35, 0.05], [0.1, 0.2, 0.8]],
                     dtype=torch.float64, requires_grad=True)
    # the closest points come from open3d in float32: finite differences with eps 1e-3
    assert torch.autograd.gradcheck(lambda x: fn(x, md), (q,), eps=1e-3, atol=2e-3, rtol=1e-2)


def test_signed_gradient_matches_finite_differences_inside():
    md = _box()
    q = torch.tensor([[0.2, 0.1, -0.05]], dtype=torch.float64, requires_grad=True)
    (g,) = torch.autograd.grad(md.sdf(q).sum(), q)
    assert torch.allclose(g, torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64), atol=1e-6)  # grows outwards
    eps = 1e-3
    fd = [(md.signed(q.detach().numpy() + eps * e) - md.signed(q.detach().numpy() - eps * e))[0] / (2 * eps)
          for e in np.eye(3)]
    assert np.allclose(g.numpy()[0], fd, atol=2e-3)


def test_backend_resolution():
    assert resolve_backend("auto", "cpu") == "exact"
    assert resolve_backend("auto", torch.device("cuda")) == "neural"
    assert resolve_backend("neural", "cpu") == "neural" and resolve_backend("exact", torch.device("cuda")) == "exact"
    with pytest.raises(ValueError):
        resolve_backend("fast", "cpu")


def test_neural_distance_has_the_mesh_distance_call():
    from pipeline.models.sdf import SDFNet

    nd = NeuralDistance(SDFNet(8, 1.0, 16, 2, kind="signed").eval())
    p = torch.rand(3, 5, 3, dtype=torch.float64, requires_grad=True)
    d = nd(p)
    assert d.shape == (3, 5) and d.dtype == torch.float64 and (d >= 0).all()
    d.sum().backward()
    assert p.grad is not None and torch.isfinite(p.grad).all()
    assert nd.kind == "signed" and nd.distance(np.zeros((4, 3))).shape == (4,)
