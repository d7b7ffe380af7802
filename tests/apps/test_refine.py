"""Keypoint refinement's building blocks: local initialisation, locality, visible views, the whole loop on a
small synthetic scene (a sphere seen by four cameras, line targets drawn by a known curve)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.apps.refine import (KeypointLocality, initial_curves, refine_curves, shrink_to_radius,
                                  visible_views)
from pipeline.apps.settings import RefineConfig
from pipeline.config.schema import Config
from pipeline.errors import ConfigError, InputError
from pipeline.geometry.cameras import make_camera, project
from pipeline.geometry.curves import evaluate
from pipeline.render.curves import render_curves
from pipeline.render.targets import RenderSet

RES = 64


def _sphere():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=3, radius=0.8)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _sphere_depth(cams) -> torch.Tensor:
    """Planar depth of the radius-0.8 sphere in each view (ray cast), inf where the ray misses it."""
    from pipeline.geometry.distance import raycasting_scene
    import open3d as o3d

    V, F = _sphere()
    scene = raycasting_scene(V, F)
    out = []
    for c in cams:
        m = c.cam_to_world()
        j, i = np.meshgrid(np.arange(RES) + 0.5, np.arange(RES) + 0.5)
        f = c.focal_px
        d = np.stack([(j - RES / 2) / f, -(i - RES / 2) / f, -np.ones_like(j)], -1)
        dirs = d @ m[:3, :3].T
        rays = np.concatenate([np.broadcast_to(m[:3, 3], dirs.shape), dirs], -1).reshape(-1, 6)
        t = scene.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy().reshape(RES, RES)
        out.append(t)  # |d_z| = 1, so the ray parameter is the planar depth
    return torch.from_numpy(np.stack(out).astype(np.float32))


def _scene():
    cams = [make_camera(10, a, res=RES) for a in (0, 90, 180, 270)]
    target = torch.tensor([[[0.82, 0.12, -0.15], [0.85, 0.2, -0.05], [0.85, 0.2, 0.05], [0.82, 0.12, 0.15]]])
    ink = render_curves(target, cams)
    depth = _sphere_depth(cams)
    return RenderSet(cams, ink, torch.ones(4, 3, RES, RES), depth), target


def test_initial_curves_start_around_their_keypoint():
    kp = torch.tensor([[0.0, 0.5, 0.5], [0.5, 0.0, -0.5]])
    init, owner = initial_curves(kp, 6, 0.02, seed=0)
    assert init.shape == (12, 4, 3) and owner.tolist() == [0] * 6 + [1] * 6
    d = (init - kp[torch.as_tensor(owner)][:, None]).norm(dim=-1)
    assert d.max() < 0.2 and d[:, 0].mean() < 0.06
    again, _ = initial_curves(kp, 6, 0.02, seed=0)
    assert torch.equal(init, again)


def test_locality_hinge_and_shrink():
    kp = torch.tensor([[0.0, 0.0, 0.0]])
    loc = KeypointLocality(kp, np.array([0, 0]), radius=0.1)
    inside = torch.zeros(2, 5, 3) + 0.05
    assert float(loc(inside)) == 0.0
    far = torch.zeros(2, 5, 3)
    far[:, :, 0] = 0.3
    far.requires_grad_(True)
    v = loc(far)
    v.backward()
    assert float(v.detach()) == pytest.approx(0.2 ** 2) and float(far.grad[0, 0, 0]) > 0
    curves = torch.tensor([[[0.0, 0, 0], [0.2, 0, 0], [0.4, 0.1, 0], [0.5, 0, 0]]])
    out, n = shrink_to_radius(curves, kp, 0.14)
    assert n == 1 and float((evaluate(out.double(), 64) - kp.double()).norm(dim=-1).max()) <= 0.14 + 1e-6
    same, n = shrink_to_radius(out, kp, 0.14)
    assert n == 0 and torch.allclose(same, out)


def test_keypoints_hidden_from_every_view_are_refused():
    renders, _ = _scene()
    front = torch.tensor([[0.8, 0.1, 0.0]])
    views, vis = visible_views(front, renders)
    assert views and vis.shape == (4, 1) and vis[0, 0] and not vis[2, 0]   # seen from azimuth 0, not 180
    with pytest.raises(InputError, match="visible in no training view"):
        visible_views(torch.tensor([[0.0, 0.0, 0.0]]), renders)           # the sphere's centre


def test_settings_are_checked():
    with pytest.raises(ConfigError, match="curves_per_keypoint"):
        RefineConfig(curves_per_keypoint=0).validate()
    with pytest.raises(ConfigError, match="max_radius"):
        RefineConfig(radius=0.2, max_radius=0.1).validate()


def test_refine_adds_local_curves_on_the_views_that_see_the_keypoint():
    renders, target = _scene()
    V, F = _sphere()
    cfg = Config()
    cfg.views.res = RES
    kp = torch.tensor([[0.8, 0.16, 0.0]])
    frozen = torch.tensor([[[-0.82, 0.0, -0.2], [-0.85, 0.1, -0.1], [-0.85, 0.1, 0.1], [-0.82, 0.0, 0.2]]])
    st = RefineConfig(curves_per_keypoint=3, iterations=30)
    res = refine_curves(frozen, kp, renders, V, F, cfg, "lines", st)
    assert res.curves.shape == (3, 4, 3) and res.owner.tolist() == [0, 0, 0]
    assert 0 in res.views and 2 not in res.views                           # the back view does not see it
    d = (evaluate(res.curves.double(), 64) - kp.double()).norm(dim=-1)
    assert float(d.max()) <= st.max_radius + 1e-6
    assert res.info["encoder"] == "lines" and res.info["n_views"] == len(res.views)
    uv, _ = project(res.curves[:, 0].double(), [renders.cameras[0]])
    assert ((uv >= 0) & (uv < RES)).all()


def test_refine_targets_hold_the_texture_lines_of_a_textured_mesh_not_its_shading():
    """Two-coloured sphere: with albedo renders the targets are the Freestyle lines plus the colour border (the
    equator, inside the silhouette); without them the Freestyle lines plus the lit surface's Canny edges."""
    from pipeline.config import load_config
    from pipeline.apps.refine import refine_targets
    from pipeline.render.targets import RenderSet, render_texture_lines, stage2_line_targets
    from tests.stages.test_final_strokes import case as _case

    plain, textured, tex, _ev, _raw, _edges = _case.__wrapped__()
    cfg = load_config("cpu")
    t = refine_targets(cfg, textured)
    assert torch.equal(t, torch.maximum(textured.freestyle, torch.from_numpy(tex)[:, None]))
    assert float(t.sum()) > float(textured.freestyle.sum()) + 100
    r = cfg.render
    assert torch.equal(refine_targets(cfg, plain),
                       stage2_line_targets(plain, sigma=r.canny_sigma, low=r.canny_low, high=r.canny_high))
    assert render_texture_lines(plain, r) is None and isinstance(textured, RenderSet)
