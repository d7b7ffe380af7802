"""Metrics against independent computations (brute force, de Casteljau, trimesh proximity)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from pipeline.evaluate.chamfer import line_chamfer, mean_line_chamfer
from pipeline.evaluate.geometry import coverage, coverage_rms, curve_metrics, precision, sample_curves
from pipeline.geometry.sampling import sample_surface


def _sphere(subdiv: int = 4):
    s = trimesh.creation.icosphere(subdivisions=subdiv, radius=1.0)
    return np.asarray(s.vertices), np.asarray(s.faces)


def _de_casteljau(p: np.ndarray, t: float) -> np.ndarray:
    pts = [np.asarray(x, dtype=np.float64) for x in p]
    while len(pts) > 1:
        pts = [(1 - t) * a + t * b for a, b in zip(pts[:-1], pts[1:])]
    return pts[0]


def _sphere_arcs(n: int, seed: int = 0) -> np.ndarray:
    """Short cubic arcs whose control points are spread along a great-circle arc (near the sphere)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        d = rng.normal(size=3)
        d -= d.dot(a) * a
        d /= np.linalg.norm(d)
        ang = np.linspace(0.0, 0.6, 4)
        pts = np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * d
        out.append(pts)
    return np.asarray(out)


# --- sampling ----------------------------------------------------------------------------------

def test_sample_curves_matches_de_casteljau_and_accepts_torch():
    rng = np.random.default_rng(1)
    curves = rng.normal(size=(5, 4, 3))
    pts = sample_curves(torch.tensor(curves, dtype=torch.float32), n_per_curve=11)
    assert pts.shape == (55, 3)
    t = np.linspace(0, 1, 11)
    ref = np.array([[_de_casteljau(c, ti) for ti in t] for c in curves]).reshape(-1, 3)
    np.testing.assert_allclose(pts, ref, atol=1e-5)
    np.testing.assert_allclose(sample_curves(curves, 11), ref, atol=1e-12)
    # end points are the end control points
    np.testing.assert_allclose(pts.reshape(5, 11, 3)[:, 0], curves[:, 0], atol=1e-6)
    np.testing.assert_allclose(pts.reshape(5, 11, 3)[:, -1], curves[:, 3], atol=1e-6)
    with pytest.raises(ValueError):
        sample_curves(np.zeros((3, 3, 3)))


def test_sample_surface_on_surface_area_uniform_and_deterministic():
    # two triangles with areas 1 : 3
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0], [5, 0, 0], [8, 0, 0], [5, 2, 0]], float)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    p = sample_surface(v, f, n=40000, seed=3)
    assert p.shape == (40000, 3)
    np.testing.assert_allclose(p[:, 2], 0.0)
    frac_small = np.mean(p[:, 0] < 2.5)
    assert abs(frac_small - 0.25) < 0.01
    # within the small triangle: uniform -> mean at the centroid
    np.testing.assert_allclose(p[p[:, 0] < 2.5].mean(0)[:2], [1 / 3, 2 / 3], atol=0.01)
    np.testing.assert_array_equal(p, sample_surface(v, f, n=40000, seed=3))
    assert not np.array_equal(p, sample_surface(v, f, n=40000, seed=4))
    vs, fs = _sphere(3)
    q = sample_surface(vs, fs, n=2000)
    _, dist, _ = trimesh.proximity.closest_point(trimesh.Trimesh(vs, fs, process=False), q)
    assert dist.max() < 1e-9


# --- coverage ------------------------------------------------------------------------------------

def test_coverage_matches_brute_force_cdist():
    vs, fs = _sphere(2)
    curves = np.random.default_rng(0).normal(scale=0.6, size=(7, 4, 3))
    cov = coverage(vs, fs, curves, n_surface=3000, n_per_curve=64, seed=5)
    surf = torch.tensor(sample_surface(vs, fs, 3000, seed=5))
    t = torch.linspace(0, 1, 64, dtype=torch.float64)
    c = torch.tensor(curves)
    b = torch.stack([(1 - t) ** 3, 3 * (1 - t) ** 2 * t, 3 * (1 - t) * t ** 2, t ** 3], 1)
    cp = torch.einsum("tk,nkd->ntd", b, c).reshape(-1, 3)
    ref = torch.cdist(surf, cp).min(dim=1).values.pow(2).mean().item()
    assert cov == pytest.approx(ref, rel=1e-10)


def test_coverage_decreases_as_curves_are_added_on_sphere():
    vs, fs = _sphere(4)
    arcs = _sphere_arcs(40)
    vals = [coverage(vs, fs, arcs[:k], n_surface=20000) for k in (1, 5, 10, 20, 40)]
    assert all(b < a for a, b in zip(vals, vals[1:])), vals
    assert vals[-1] < 0.25 * vals[0]


def test_coverage_stable_when_sampling_doubles():
    vs, fs = _sphere(4)
    arcs = _sphere_arcs(30, seed=2)
    a = coverage(vs, fs, arcs, n_surface=20000, n_per_curve=400)
    b = coverage(vs, fs, arcs, n_surface=20000, n_per_curve=800)
    assert abs(a - b) / b < 0.01
    # also at the minimum that metrics.md allows
    c = coverage(vs, fs, arcs, n_surface=20000, n_per_curve=200)
    assert abs(c - a) / a < 0.01
    assert coverage_rms(a) == pytest.approx(math.sqrt(a))


# --- precision -----------------------------------------------------------------------------------

def test_precision_matches_trimesh_closest_point():
    vs, fs = _sphere(2)
    curves = np.random.default_rng(4).uniform(-1.3, 1.3, size=(15, 4, 3))
    got = precision(vs, fs, curves, n_per_curve=20)  # 300 points
    pts = sample_curves(curves, 20)
    _, dist, _ = trimesh.proximity.closest_point(trimesh.Trimesh(vs, fs, process=False), pts)
    assert got == pytest.approx(float(np.mean(dist)), rel=1e-4, abs=1e-6)


def test_precision_of_curves_on_the_surface_is_zero():
    # a flat 2x2 grid in z = 0: any planar curve inside the square lies exactly on the surface
    g = trimesh.creation.box(extents=(2, 2, 2))
    grid = trimesh.Trimesh(*trimesh.remesh.subdivide(
        np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float),
        np.array([[0, 1, 2], [0, 2, 3]])), process=False)
    rng = np.random.default_rng(0)
    curves = rng.uniform(-0.9, 0.9, size=(10, 4, 3))
    curves[..., 2] = 0.0
    assert precision(grid.vertices, grid.faces, curves) < 1e-6
    # curves on the faces of a cube
    cube_curves = rng.uniform(-0.9, 0.9, size=(10, 4, 3))
    cube_curves[..., 0] = 1.0
    assert precision(g.vertices, g.faces, cube_curves) < 1e-6
    # and off the surface by a known offset
    lifted = curves.copy()
    lifted[..., 2] = 0.25
    assert precision(grid.vertices, grid.faces, lifted) == pytest.approx(0.25, rel=1e-5)


def test_curve_metrics_dict():
    vs, fs = _sphere(2)
    out = curve_metrics(vs, fs, _sphere_arcs(4))
    assert set(out) == {"coverage", "coverage_rms", "precision", "n_curves"}
    assert out["n_curves"] == 4 and out["precision"] < 0.02


# --- line chamfer --------------------------------------------------------------------------------

def _line_image(h=64, w=64, col=20):
    img = np.zeros((h, w), np.float32)
    img[5:60, col] = 1.0
    return img


def test_line_chamfer_identical_shift_symmetric():
    a = _line_image()
    assert line_chamfer(a, a) == 0.0
    for k in (1, 3, 7):
        assert line_chamfer(a, np.roll(a, k, axis=1)) == pytest.approx(k)
    # a thick square outline shifted diagonally: every pixel moves by k*sqrt(2) at most
    sq = np.zeros((96, 96), np.float32)
    sq[20:60, 20:22] = sq[20:60, 58:60] = sq[20:22, 20:60] = sq[58:60, 20:60] = 1
    d = line_chamfer(sq, np.roll(sq, (3, 3), axis=(0, 1)))
    assert 2.0 < d <= 3 * math.sqrt(2) + 1e-9
    rng = np.random.default_rng(0)
    x, y = (rng.random((50, 40)) > 0.9).astype(float), (rng.random((50, 40)) > 0.95).astype(float)
    assert line_chamfer(x, y) == pytest.approx(line_chamfer(y, x))
    assert line_chamfer(x, y) > 0


def test_line_chamfer_threshold_shapes_and_empty_sets():
    a = _line_image()
    gray = 0.4 * a  # ink 0.4 < 0.5: not a line pixel
    blank = np.zeros_like(a)
    assert line_chamfer(blank, blank) == 0.0
    assert line_chamfer(gray, blank) == 0.0
    diag = math.hypot(64, 64)
    assert line_chamfer(a, blank) == pytest.approx(diag)
    assert line_chamfer(blank, a) == pytest.approx(diag)
    assert line_chamfer(a[None, None], torch.tensor(a)[None]) == 0.0
    with pytest.raises(ValueError):
        line_chamfer(a, a[:32])


def test_mean_line_chamfer_batches():
    a = _line_image()
    batch_c = np.stack([a, a, a])[:, None]
    batch_t = np.stack([a, np.roll(a, 2, 1), np.roll(a, 4, 1)])[:, None]
    assert mean_line_chamfer(batch_c, batch_t) == pytest.approx(2.0)
    assert mean_line_chamfer(list(batch_c[:, 0]), torch.tensor(batch_t)) == pytest.approx(2.0)
    with pytest.raises(ValueError):
        mean_line_chamfer(batch_c[:2], batch_t)


def test_perceptual_metrics_are_null_without_weights(tmp_path, monkeypatch):
    """No pretrained weights here: both perceptual numbers are None with the reason, never a random net's."""
    import torch

    from pipeline.evaluate.perceptual import perceptual_metrics

    monkeypatch.setenv("WIR3D_WEIGHTS", str(tmp_path))
    monkeypatch.setenv("WIR3D_OFFLINE", "1")
    ink = torch.zeros(2, 1, 224, 224)
    ink[:, :, 100:103, 50:150] = 1.0
    target = torch.ones(2, 3, 224, 224)
    out = perceptual_metrics(ink, target, weights_dir=str(tmp_path))
    assert out["lpips"] is None and out["clip_img"] is None
    assert "alexnet" in out["perceptual_note"] and "ViT-B-32" in out["perceptual_note"]


def test_clip_image_score_is_one_for_identical_images():
    import torch

    from pipeline.models.encoder import resolve_encoder
    from pipeline.evaluate.perceptual import clip_image_score

    enc = resolve_encoder("clip-random", "ViT-B/32").encoder   # code path only; never a reported number
    img = torch.rand(2, 3, 224, 224)
    assert abs(clip_image_score(img, img, enc) - 1.0) < 1e-5
    assert clip_image_score(img, 1 - img, enc) < 1.0


def test_lpips_score_is_lpips_on_the_views():
    """lpips_score against ``lpips.LPIPS`` itself (its own [0, 1] -> [-1, 1] scaling, normalize=True), on the
    same weights: per-view distances averaged, images resized to 224 first."""
    import lpips
    import torch.nn.functional as F

    from pipeline.evaluate.perceptual import lpips_score
    from pipeline.models.lpips import build_lpips

    model = build_lpips("alex-random")
    direct = lpips.LPIPS(net="alex", pnet_rand=True, verbose=False).eval()
    direct.load_state_dict(model.state_dict())
    g = torch.Generator().manual_seed(0)
    a = torch.rand(3, 3, 224, 224, generator=g)
    b = (a + 0.4 * torch.rand(3, 3, 224, 224, generator=g) - 0.2).clamp(0, 1)
    with torch.no_grad():
        per_view = direct(a, b, normalize=True).flatten()
    assert per_view.shape == (3,) and (per_view > 0).all() and per_view.std() > 0
    assert lpips_score(a, b, model) == pytest.approx(float(per_view.mean()), rel=1e-5)
    assert lpips_score(a, a, model) == pytest.approx(0.0, abs=1e-7)
    assert lpips_score(a, b, model) < lpips_score(a, 1 - a, model)
    # other sizes are resized to 224 (antialiased bilinear) before the network sees them
    small_a, small_b = a[:, :, ::2, ::2], b[:, :, ::2, ::2]
    up = lambda x: F.interpolate(x, size=(224, 224), mode="bilinear", antialias=True, align_corners=False)  # noqa: E731
    with torch.no_grad():
        ref = float(direct(up(small_a), up(small_b), normalize=True).mean())
    assert lpips_score(small_a, small_b, model) == pytest.approx(ref, rel=1e-5)
