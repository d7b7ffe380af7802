"""Texture metrics (metrics.md "Texture") against independent computations on tiny procedural cases: the colour
border of a two-coloured sphere is its equator (vertex colours, and two Kd materials through the atlas), an image
edge maps through the UVs; the eval's texture keys are null with the reason, and ``_all`` = ``_visible``, for a
mesh without an appearance."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch
from scipy.spatial.distance import cdist

from pipeline.evaluate.lines import line_scores
from pipeline.evaluate.texture import NO_APPEARANCE, VOXEL, texture_edge_points, texture_recall
from pipeline.geometry.cameras import make_camera
from pipeline.mesh.appearance import Material, build_appearance
from pipeline.render.targets import RenderSet
from pipeline.stages.evaluate import texture_line_metrics, texture_recall_metrics

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "render"))
from test_texture_lines import BOTTOM, TOP, two_colour_sphere  # noqa: E402

K = 4 / 3 * np.tan(np.pi / 8)  # cubic Bézier quarter circle


def _circle(y: float, radius: float, quarters: tuple[int, ...] = (0, 1, 2, 3)) -> np.ndarray:
    """(Q, 4, 3) cubic Béziers on the circle of ``radius`` at height ``y`` (quarters 0..3 from +x)."""
    out = []
    for q in quarters:
        a, b = q * np.pi / 2, (q + 1) * np.pi / 2
        p0, p3 = np.array([np.cos(a), np.sin(a)]), np.array([np.cos(b), np.sin(b)])
        t0, t3 = np.array([-np.sin(a), np.cos(a)]), np.array([-np.sin(b), np.cos(b)])
        ctrl = np.stack([p0, p0 + K * t0, p3 - K * t3, p3]) * radius
        out.append(np.stack([ctrl[:, 0], np.full(4, y), ctrl[:, 1]], axis=1))
    return np.asarray(out)


def _brute_recall(points: np.ndarray, y: float, radius: float, lo: float, hi: float) -> float:
    """Share of points within 0.02 of the exact arc (angles lo..hi) of that circle."""
    ang = np.linspace(lo, hi, 20000)
    arc = np.stack([radius * np.cos(ang), np.full_like(ang, y), radius * np.sin(ang)], axis=1)
    return float((cdist(points, arc).min(axis=1) <= 0.02).mean())


def test_vertex_colour_border_is_the_equator_and_recall_matches_brute_force():
    V, F, C = two_colour_sphere()
    pts = texture_edge_points(V, F, colors=C)
    # the midpoints of the 64 equator edges: radius cos(pi / 64), every 2 pi / 64 from pi / 64
    assert len(pts) == 64 and np.abs(pts[:, 1]).max() < 1e-9
    assert np.allclose(np.hypot(pts[:, 0], pts[:, 2]), np.cos(np.pi / 64))
    ang = np.sort(np.mod(np.arctan2(pts[:, 2], pts[:, 0]), 2 * np.pi))
    assert np.allclose(ang, np.pi / 64 + np.arange(64) * 2 * np.pi / 64)
    keys = np.floor(pts / VOXEL)
    assert len(np.unique(keys, axis=0)) == len(pts)  # one point per voxel
    assert texture_recall(pts, _circle(0.0, 1.0)) > 0.99
    assert texture_recall(pts, _circle(0.5, np.sqrt(0.75))) == 0.0
    half = texture_recall(pts, torch.as_tensor(_circle(0.0, 1.0, (0, 1))))
    assert abs(half - _brute_recall(pts, 0.0, 1.0, 0.0, np.pi)) < 0.01 and 0.45 < half < 0.56
    assert texture_recall(pts, np.zeros((0, 4, 3))) == 0.0
    assert texture_edge_points(V, F, colors=np.full_like(C, 0.5)).shape == (0, 3)  # one colour: no border


def test_two_kd_materials_give_the_equator_and_no_tile_borders():
    V, F, _ = two_colour_sphere()
    top = V[F].mean(axis=1)[:, 1] > 0
    mats = [Material("top", color=TOP), Material("bottom", color=BOTTOM), Material("third", color=(0.2, 0.9, 0.2))]
    V2, F2, app = build_appearance(V, F, np.where(top, 0, 1), mats)
    assert app.info["kind"] == "material_colors" and app.image is not None
    image = np.asarray(app.image.convert("RGB"), np.float64) / 255.0
    pts = texture_edge_points(V2, F2, app.uv, image, app.colors)
    assert len(pts) == 64 and np.abs(pts[:, 1]).max() < 1e-9  # the border between the faces, not the tiles


def _square(n: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The square [-0.5, 0.5]^2 at z = 0 as an n x n grid (V, F) with UVs = (x, y) + 0.5, and an image: red left
    half, white right half."""
    g = np.linspace(-0.5, 0.5, n + 1)
    X, Y = np.meshgrid(g, g)
    V = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    idx = np.arange(V.shape[0]).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    image = np.ones((128, 128, 3))
    image[:, :64] = (0.9, 0.1, 0.1)
    return V, F, image


def test_an_image_edge_maps_through_the_uvs():
    V, F, image = _square()
    pts = texture_edge_points(V, F, V[:, :2] + 0.5, image)
    assert len(pts) > 100 and np.abs(pts[:, 0]).max() <= 1.5 / 128 and np.abs(pts[:, 2]).max() < 1e-12
    assert pts[:, 1].min() < -0.45 and pts[:, 1].max() > 0.45  # the whole edge but the chart border
    assert np.abs(pts[:, 1]).max() <= 0.5 - 3 / 128


def test_an_image_edge_shared_by_two_charts_maps_onto_both():
    """A mirrored chart (two halves of a model on the same texels, as game assets save texture space): the image
    edge is on both copies of the square, and on each exactly where it is with one copy alone."""
    V1, F1, image = _square()
    one = texture_edge_points(V1, F1, V1[:, :2] + 0.5, image)
    V2 = V1 * [-1.0, 1.0, 1.0] + [0.0, 0.0, 1.0]      # the mirror image, one unit away, on the same texels
    V = np.concatenate([V1, V2])
    F = np.concatenate([F1, F1[:, ::-1] + len(V1)])
    uv = np.concatenate([V1[:, :2], V1[:, :2]]) + 0.5
    both = texture_edge_points(V, F, uv, image)
    front, back = both[both[:, 2] < 0.5], both[both[:, 2] > 0.5]
    assert len(front) == len(one) and np.allclose(np.sort(front[:, 1]), np.sort(one[:, 1]))
    assert len(back) == len(one) and np.allclose(np.sort(back[:, 1]), np.sort(one[:, 1]))
    assert np.abs(back[:, 0]).max() <= 1.5 / 128


def _clean(tmp_path, colours: bool) -> Path:
    V, F, C = two_colour_sphere()
    extra = {"colors": C} if colours else {}
    for name in ("mesh.npz", "render_mesh.npz"):
        np.savez(tmp_path / name, vertices=V, faces=F, **extra)
    return tmp_path


def _novel(albedo: bool) -> RenderSet:
    cams = [make_camera(10.0, a, res=32) for a in (0.0, 180.0)]
    fv = torch.zeros(2, 1, 32, 32)
    fv[:, 0, 16, 4:28] = 1.0
    alb = torch.ones(2, 3, 32, 32)
    alb[:, :, :16, 8:24] = torch.tensor([0.9, 0.2, 0.1])[:, None, None]
    alb[:, :, 16:, 8:24] = torch.tensor([0.1, 0.3, 0.9])[:, None, None]
    depth = torch.full((2, 32, 32), float("inf"))
    depth[:, 4:28, 8:24] = 2.0
    return RenderSet(cams, fv, None, depth if albedo else None, fv, alb if albedo else None,
                     torch.isfinite(depth) if albedo else None)


def test_eval_texture_keys_are_null_with_a_reason_without_an_appearance(tmp_path):
    curves = torch.as_tensor(_circle(0.0, 1.0))
    m = texture_recall_metrics(_clean(tmp_path, colours=False), curves)
    assert m == {"texture_recall": None, "texture_note": NO_APPEARANCE}
    vis = [np.zeros((32, 32), np.float32) for _ in range(2)]
    vis[0][15:18, 6:26] = 1.0
    t = texture_line_metrics(_novel(albedo=False), vis, textured=False)
    assert t["line_precision_texture"] is None and t["line_recall_texture"] is None
    assert t["texture_lines_note"] == NO_APPEARANCE
    visible = line_scores(vis, list(_novel(False).freestyle_visible[:, 0].numpy()), suffix="_visible")
    for k in ("precision", "recall", "f"):
        assert t[f"line_{k}_all"] == visible[f"line_{k}_visible"]


def test_eval_texture_keys_with_an_appearance(tmp_path):
    m = texture_recall_metrics(_clean(tmp_path, colours=True), torch.as_tensor(_circle(0.0, 1.0)))
    assert m["texture_recall"] > 0.99 and m["texture_edge_points"] == 64 and "texture_note" not in m
    vis = [np.zeros((32, 32), np.float32) for _ in range(2)]
    vis[0][15:17, 6:26] = 1.0   # on the colour border of view 0 only
    t = texture_line_metrics(_novel(albedo=True), vis, textured=True)
    assert 0.0 < t["line_recall_texture"] <= 0.5 and t["line_precision_texture"] == 0.5  # view 1 scores 0
    assert t["line_recall_all"] > 0 and "texture_lines_note" not in t
