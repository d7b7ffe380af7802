"""Texture lines (metrics.md "Texture"): on a two-coloured sphere rendered by the real Blender worker (albedo +
depth) they lie on the projected colour border in every view and cover it (and come back unchanged from the file
the render stage saves them in); a grey sphere has none; and on a synthetic image the silhouette never becomes a
texture line."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.ndimage import distance_transform_edt

from pipeline.geometry.cameras import make_camera, project
from pipeline.render import RenderSettings, render_views
from pipeline.render.targets import (load_metric_texture_lines, load_render_set, texture_lines,
                                     write_metric_texture_lines)

RES = 128
#: every side: below, level and above the equator, front and back
CAMS = [make_camera(e, a, res=RES) for e in (-30.0, -10.0, 10.0, 30.0) for a in (30.0, 210.0)]
TOP, BOTTOM = (0.9, 0.2, 0.1), (0.1, 0.3, 0.9)


def two_colour_sphere(n: int = 64, coloured: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Unit lat-long sphere (V, 3), faces (F, 3), per-vertex colours (V, 3) or None: the upper hemisphere TOP, the
    lower BOTTOM, the equator ring doubled so the border is sharp (y = 0)."""
    ph = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    V, F, C = [], [], []
    for (t0, t1), col in (((0.0, np.pi / 2), TOP), ((np.pi / 2, np.pi), BOTTOM)):
        th = np.linspace(t0, t1, n // 4 + 1)
        base = sum(len(v) for v in V)
        P = np.stack([np.sin(th)[:, None] * np.cos(ph), np.cos(th)[:, None] + 0 * ph,
                      np.sin(th)[:, None] * np.sin(ph)], axis=-1).reshape(-1, 3)
        V.append(P)
        C.append(np.tile(col, (len(P), 1)))
        for r in range(len(th) - 1):
            for k in range(n):
                a, b = base + r * n + k, base + r * n + (k + 1) % n
                F += [[a, b + n, b], [a, a + n, b + n]]
    V, F = np.concatenate(V), np.asarray(F)
    nrm = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    flip = (nrm * V[F].mean(axis=1)).sum(axis=1) < 0
    F[flip] = F[flip][:, ::-1]   # outward
    return V, F, (np.concatenate(C) if coloured else None)


def _render(tmp_path, coloured: bool):
    V, F, C = two_colour_sphere(coloured=coloured)
    npz = tmp_path / "sphere.npz"
    np.savez(npz, vertices=V, faces=F, **({"colors": C} if coloured else {}))
    render_views(npz, CAMS, tmp_path / "r", settings=RenderSettings(res=RES), kinds=("albedo", "depth"),
                 threads=1, timeout_s=120)
    r = load_render_set(tmp_path / "r")
    mask = r.albedo_mask.numpy()
    assert np.array_equal(mask, np.isfinite(r.depth.numpy()))   # the albedo's alpha is the visible surface
    lines = texture_lines(r.albedo.permute(0, 2, 3, 1).numpy(), mask)
    # what the render stage saves for the evaluation: the same lines, back from their bit-packed file
    assert load_metric_texture_lines(tmp_path) is None
    assert np.array_equal(write_metric_texture_lines(tmp_path / "r"), lines)
    assert np.array_equal(load_metric_texture_lines(tmp_path / "r"), lines)
    return lines, mask


def _equator(cam) -> np.ndarray:
    """(R, R) bool: pixels of the equator's visible half (the side facing the camera)."""
    ph = np.linspace(0.0, 2 * np.pi, 4000, endpoint=False)
    p = np.stack([np.cos(ph), np.zeros_like(ph), np.sin(ph)], axis=1)
    p = p[((np.asarray(cam.eye) - p) * p).sum(axis=1) > 0]
    uv, _ = project(torch.as_tensor(p), [cam])
    out = np.zeros((RES, RES), dtype=bool)
    j, i = np.floor(uv[0].numpy()).astype(int).T
    ok = (i >= 0) & (i < RES) & (j >= 0) & (j < RES)
    out[i[ok], j[ok]] = True
    return out


def test_texture_lines_lie_on_the_colour_border_from_every_side(tmp_path):
    lines, mask = _render(tmp_path, coloured=True)
    for v, cam in enumerate(CAMS):
        eq = _equator(cam)
        assert lines[v].sum() > 40, (v, int(lines[v].sum()))
        d_line = distance_transform_edt(~eq)[lines[v]]
        assert (d_line <= 1.5).all(), (v, float(d_line.max()))            # nothing off the border
        deep = eq & (distance_transform_edt(mask[v]) > 5)                   # the border away from the outline
        d_eq = distance_transform_edt(~lines[v])[deep]
        assert deep.sum() > 40 and (d_eq <= 1.5).mean() > 0.97, (v, float((d_eq <= 1.5).mean()))
    # stable: the same border length from every side (front and back of each elevation alike)
    n = lines.sum(axis=(1, 2)).reshape(4, 2)
    assert (np.abs(n[:, 0] - n[:, 1]) <= 0.1 * n.max(axis=1)).all(), n


def test_a_grey_sphere_has_no_texture_lines(tmp_path):
    lines, mask = _render(tmp_path, coloured=False)
    assert mask.any(axis=(1, 2)).all() and not lines.any()


def test_the_silhouette_is_not_a_texture_line():
    yy, xx = np.mgrid[0:96, 0:96] + 0.5
    disc = (xx - 48) ** 2 + (yy - 48) ** 2 < 36 ** 2
    alb = np.ones((1, 96, 96, 3))
    alb[0][disc] = (0.3, 0.3, 0.3)                  # a dark surface on white: a strong outline
    alb[0][disc & (xx > 48)] = (0.8, 0.3, 0.3)      # ... and one colour border, x = 48
    lines = texture_lines(alb, disc[None])[0]
    assert lines.any() and (np.abs(xx[lines] - 48) <= 1.0).all()
    assert (distance_transform_edt(disc)[lines] > 2).all()
    with pytest.raises(ValueError):
        texture_lines(alb[0], disc)
