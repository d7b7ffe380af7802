"""Appearance in the renders: procedural files with every kind of appearance (tests/appearance_files.py)
go through the real loader, the clean stage and one Blender worker each (96 px, surface + albedo); the
colours must be where the file puts them. The albedo kind is checked to be unlit: exact colours, no
gradient."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

import appearance_files as af
from pipeline.geometry.cameras import make_camera, project
from pipeline.mesh.clean import clean_mesh, write_clean_mesh
from pipeline.render import RenderSettings, render_views
from pipeline.render.targets import read_albedo

RES = 96
CAM = make_camera(0.0, 90.0, res=RES)   # on +z, looking at the quads (x right, y up)


def _render(folder, path):
    r = clean_mesh(path)
    write_clean_mesh(r, folder / "clean")
    tex = folder / "clean" / "texture.png"
    render_views(folder / "clean" / "render_mesh.npz", [CAM], folder / "render",
                 settings=RenderSettings(res=RES, surface_samples=4), texture=tex if tex.is_file() else None,
                 kinds=("surface", "albedo"), threads=1, timeout_s=120)
    img = {"surface": np.asarray(Image.open(folder / "render" / "surface" / "0000.png").convert("RGB"), dtype=np.int64)}
    rgb, mask = read_albedo(folder / "render" / "albedo" / "0000.png")   # RGBA: alpha = the surface
    img["albedo"] = np.rint(rgb * 255).astype(np.int64)
    img["albedo_mask"] = mask
    return r, img


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("appearance")
    out = {}
    for name, make in (("obj", af.obj_scene), ("ply", af.ply_scene), ("glb", af.glb_scene)):
        path, probes = make(root / name)
        r, img = _render(root / name, path)
        out[name] = (r, img, probes)
    r, img = _render(root / "grey", af.grey_sphere(root / "grey"))
    out["grey"] = (r, img, [])
    return out


def _pixel(r, x, y):
    q = (np.array([[x, y, 0.0]]) - r.center) / r.scale
    uv, _ = project(torch.as_tensor(q), [CAM])
    u, v = uv[0, 0].numpy()
    return int(v), int(u)


def _check(scene):
    r, img, probes = scene
    for (x, y), want in probes:
        i, j = _pixel(r, x, y)
        assert tuple(img["albedo"][i, j]) == want, ((x, y), want, img["albedo"][i, j])
        lit = img["surface"][i, j]
        for a in range(3):   # lit: darker, but the same hue
            for b in range(3):
                if want[a] - want[b] >= 100:
                    assert lit[a] - lit[b] >= 0.4 * (want[a] - want[b]), ((x, y), want, lit)


@pytest.mark.slow
def test_obj_materials_textures_kd_and_vertex_colours(scenes):
    """Two textures (Windows paths), Kd only, a missing image (its Kd), v colours, a two-Kd sphere."""
    _check(scenes["obj"])
    assert scenes["obj"][0].meta["appearance"]["kind"] == "mixed"


@pytest.mark.slow
def test_ply_vertex_colours(scenes):
    _check(scenes["ply"])


@pytest.mark.slow
def test_glb_primitives_factor_and_texture(scenes):
    _check(scenes["glb"])


@pytest.mark.slow
def test_albedo_is_unlit(scenes):
    r, img, _ = scenes["obj"]
    i, j = _pixel(r, 1.0, -0.5)                                   # the red / blue sphere (radius 0.4)
    k = _pixel(r, 1.5, -0.5)[1] - j                               # a little more than its radius in pixels
    box = (slice(i - k, i + k + 1), slice(j - k, j + k + 1))
    alb = {tuple(c) for c in img["albedo"][box].reshape(-1, 3)} - {(255, 255, 255)}
    assert alb == {af.RED, af.BLUE}
    lit = {tuple(c) for c in img["surface"][box].reshape(-1, 3)}
    assert len(lit) > 20                                          # the lit render has a gradient
    r, img, _ = scenes["grey"]
    alb = img["albedo"].reshape(-1, 3)
    on = (alb != 255).any(axis=1)
    assert on.mean() > 0.2
    assert {tuple(c) for c in alb[on]} == {af.GREY}               # uniform, RenderSettings.grey (0.7 linear)
    assert len({tuple(c) for c in img["surface"].reshape(-1, 3)[on]}) > 20
