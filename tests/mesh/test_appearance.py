"""Appearance on the way in (pipeline/mesh/appearance.py, obj.py, load.py): every kind a file carries is
found, recorded in mesh_meta.json, kept through repair and decimation; files without it are unchanged."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from PIL import Image

import appearance_files as af
from conftest import SHARED_MESHES
from pipeline.errors import collect_warnings
from pipeline.mesh.appearance import srgb_encode
from pipeline.mesh.clean import clean_mesh, write_clean_mesh
from pipeline.mesh.load import load_mesh, mesh_content_hash


def atlas_at(r, uv: np.ndarray) -> np.ndarray:
    """(N, 3) atlas pixels at (N, 2) UVs (v up)."""
    px = np.asarray(r.texture.convert("RGB"))
    H, W = px.shape[:2]
    return px[np.clip(((1 - uv[:, 1]) * H).astype(int), 0, H - 1), np.clip((uv[:, 0] * W).astype(int), 0, W - 1)]


def test_obj_scene_is_recorded_and_written(tmp_path, capsys):
    path, _ = af.obj_scene(tmp_path)
    with collect_warnings() as seen:
        r = clean_mesh(path)
    # only the missing image is a warning (one line), and the material keeps its Kd colour
    assert seen.messages == ["texture image 'missing.png' of material 'lostD' not found; the material uses its Kd colour"]
    app = r.meta["appearance"]
    assert app["kind"] == "mixed" and app["vertex_colors"] and app["tiles"] == 7   # 2 images + 5 colours
    mats = {m["name"]: m for m in app["materials"]}
    assert mats["texA"]["image"] == "textures/a.png" and mats["texA"]["image_size"] == [16, 16]
    assert mats["texB"]["image"] == "b.png" and mats["texB"]["uses"] == "image"
    assert mats["kdC"]["color"] == [1.0, 0.0, 1.0] and mats["kdC"]["uses"] == "color"
    assert mats["lostD"]["image"] == "missing.png" and mats["lostD"]["image_size"] is None
    assert r.texture.size == tuple(app["atlas_size"])
    out = write_clean_mesh(r, tmp_path / "clean")
    meta = json.loads(out["meta"].read_text())
    assert meta["appearance"] == json.loads(json.dumps(app)) and meta["textured"]
    with np.load(out["render_mesh_npz"]) as d:
        assert d["colors"].shape == (len(d["vertices"]), 3) and d["uv"].shape == (len(d["vertices"]), 2)
    assert Image.open(out["texture"]).size == r.texture.size
    # the v colours are in mesh.obj; the Windows-style texture paths count in the content hash
    assert any(line.count(" ") == 6 for line in out["mesh_obj"].read_text().splitlines() if line.startswith("v "))
    h = mesh_content_hash(path)
    af.halves(af.GREEN, af.RED).save(tmp_path / "textures" / "a.png")
    assert mesh_content_hash(path) != h


def test_kd_only_obj(tmp_path):
    V, _, F = af.quad(0, 0)
    V2, _, F2 = af.quad(1, 0)
    (tmp_path / "k.mtl").write_text("newmtl a\nKd 0.2 0.4 0.6\nnewmtl b\nKd 1 0.5 0\n")
    text = "mtllib k.mtl\n" + "".join("v %g %g %g\n" % tuple(v) for v in np.r_[V, V2])
    text += "usemtl a\n" + "".join("f %d %d %d\n" % tuple(f + 1) for f in F)
    text += "usemtl b\n" + "".join("f %d %d %d\n" % tuple(f + 5) for f in F2)
    (tmp_path / "k.obj").write_text(text)
    r = clean_mesh(tmp_path / "k.obj")
    assert r.meta["appearance"]["kind"] == "material_colors" and r.colors is None
    want = np.round(srgb_encode(np.array([[0.2, 0.4, 0.6], [1, 0.5, 0]])) * 255)
    got = atlas_at(r, r.uv[r.faces[:, 0]])
    x = r.to_original(r.vertices[r.faces].mean(axis=1))[:, 0]
    assert (got[x < 0.5] == want[0]).all() and (got[x > 0.5] == want[1]).all()


@pytest.mark.parametrize("scale", [1.0, 255.0])
def test_obj_vertex_colours(tmp_path, scale):
    s = trimesh.creation.icosphere(subdivisions=1)
    C = (s.vertices[:, :1] > 0) * np.array([[1.0, 0.0, 0.0]]) + (s.vertices[:, :1] <= 0) * np.array([[0, 0, 1.0]])
    text = "".join("v %g %g %g %g %g %g\n" % (*v, *(c * scale)) for v, c in zip(s.vertices, C))
    text += "".join("f %d %d %d\n" % tuple(f + 1) for f in s.faces)
    (tmp_path / "c.obj").write_text(text)
    m = load_mesh(tmp_path / "c.obj")
    assert len(m.vertices) == len(s.vertices)                       # per-vertex colours: nothing split
    r = clean_mesh(tmp_path / "c.obj")
    assert r.meta["appearance"]["kind"] == "vertex_colors" and r.uv is None and r.texture is None
    ref = {tuple(np.round(v, 6)): c for v, c in zip(s.vertices / np.abs(s.vertices).max(), C)}
    back = r.to_original(r.vertices)
    for v, c in zip(back, r.colors):
        assert np.allclose(ref[tuple(np.round(v / np.abs(s.vertices).max(), 6))], c)


def test_ply_colours_keep_their_seam_and_decimate(tmp_path):
    path, _ = af.ply_scene(tmp_path)
    r = clean_mesh(path)
    assert r.meta["appearance"]["kind"] == "vertex_colors"
    assert len(r.vertices) == 8                                     # the red / blue seam stays split
    assert r.meta["counts_after_welded_by_position"]["vertices"] == 6
    # a finer mesh with a colour seam, decimated for rendering: the colours ride along, still two
    s = trimesh.creation.icosphere(subdivisions=5)
    cols = np.where(s.vertices[:, 1:2] > 0, [[255, 0, 0, 255]], [[0, 0, 255, 255]]).astype(np.uint8)
    s.visual = trimesh.visual.ColorVisuals(s, vertex_colors=cols)
    s.export(tmp_path / "fine.ply")
    r = clean_mesh(tmp_path / "fine.ply", decimate_above=5000, decimate_target=2000)
    assert len(r.render_faces) <= 2100 and r.render_colors.shape == (len(r.render_vertices), 3)
    assert {tuple(c) for c in np.round(r.render_colors, 6)} == {(1.0, 0.0, 0.0), (0.0, 0.0, 1.0)}
    top = r.render_vertices[:, 1] > 0.1
    assert (r.render_colors[top] == [1, 0, 0]).all() and (r.render_colors[r.render_vertices[:, 1] < -0.1] == [0, 0, 1]).all()
    out = write_clean_mesh(r, tmp_path / "clean")
    with np.load(out["render_mesh_npz"]) as d:
        assert d["colors"].shape == (len(d["vertices"]), 3)


def test_glb_scene_materials(tmp_path):
    path, _ = af.glb_scene(tmp_path)
    r = clean_mesh(path)
    app = r.meta["appearance"]
    assert app["kind"] == "mixed" and app["tiles"] == 4             # tex, tinted, plain, white (painted)
    mats = {m["name"]: m for m in app["materials"]}
    assert mats["plain"]["color"] == [1.0, 0.0, 1.0] and mats["plain"]["uses"] == "color"
    assert mats["tinted"]["color"] == [0.0, 1.0, 0.0] and mats["tinted"]["image"] == "embedded"
    assert r.meta["warnings"] == []


def test_faces_without_uv_and_unreadable_images(tmp_path):
    af.halves(af.RED, af.GREEN).save(tmp_path / "t.png")
    (tmp_path / "bad.png").write_bytes(b"not a png")
    (tmp_path / "m.mtl").write_text("newmtl t\nKd 0 0 1\nmap_Kd t.png\nnewmtl bad\nKd 0 1 0\nmap_Kd bad.png\n")
    V, UV, F = af.quad(0, 0)
    V2, _, F2 = af.quad(1, 0)
    V3, _, F3 = af.quad(2, 0)
    text = "mtllib m.mtl\n" + "".join("v %g %g %g\n" % tuple(v) for v in np.r_[V, V2, V3])
    text += "".join("vt %g %g\n" % tuple(t) for t in UV) + "usemtl t\n"
    text += "".join("f %d/%d %d/%d %d/%d\n" % tuple(np.repeat(f + 1, 2)) for f in F)
    text += "".join("f %d %d %d\n" % tuple(f + 5) for f in F2)    # textured material, no UVs: its Kd
    text += "usemtl bad\n" + "".join("f %d %d %d\n" % tuple(f + 9) for f in F3)
    (tmp_path / "u.obj").write_text(text)
    with collect_warnings() as seen:
        r = clean_mesh(tmp_path / "u.obj")
    assert len(seen.messages) == 1 and "bad.png" in seen.messages[0] and "could not be read" in seen.messages[0]
    assert r.meta["appearance"]["kind"] == "atlas"
    assert any("faces without UVs use its colour" in n for n in r.meta["notes"])
    x = r.to_original(r.vertices[r.faces].mean(axis=1))[:, 0]
    got = atlas_at(r, r.uv[r.faces].mean(axis=1))
    assert (got[(x > 0.6) & (x < 1.4)] == [0, 0, 255]).all() and (got[x > 1.6] == [0, 255, 0]).all()


def test_windows_jpeg_path_is_one_texture(tmp_path):
    (tmp_path / "Tex").mkdir()
    Image.new("RGB", (8, 8), (200, 30, 30)).save(tmp_path / "Tex" / "skin.jpg", quality=95)
    (tmp_path / "m.mtl").write_text("newmtl s\nKd 0.8 0.8 0.8\nmap_Kd -s 1 1 1 .\\tex\\SKIN.jpg\n")
    V, UV, F = af.quad(0, 0)
    text = "mtllib m.mtl\nusemtl s\n" + "".join("v %g %g %g\n" % tuple(v) for v in V)
    text += "".join("vt %g %g\n" % tuple(t) for t in UV)
    text += "".join("f %d/%d %d/%d %d/%d\n" % tuple(np.repeat(f + 1, 2)) for f in F)
    (tmp_path / "w.obj").write_text(text)
    r = clean_mesh(tmp_path / "w.obj")
    assert r.meta["textured"] and r.meta["appearance"]["kind"] == "texture" and r.texture.size == (8, 8)
    assert r.meta["warnings"] == []
    h = mesh_content_hash(tmp_path / "w.obj")
    Image.new("RGB", (8, 8), (10, 30, 30)).save(tmp_path / "Tex" / "skin.jpg")
    assert mesh_content_hash(tmp_path / "w.obj") != h


def test_plain_mesh_has_no_appearance(tmp_path):
    r = clean_mesh(af.grey_sphere(tmp_path))
    assert r.meta["appearance"]["kind"] == "none" and not r.meta["textured"]
    out = write_clean_mesh(r, tmp_path / "clean")
    assert "texture" not in out and not (tmp_path / "clean" / "texture.png").exists()
    for key in ("mesh_npz", "render_mesh_npz"):
        with np.load(out[key]) as d:
            assert set(d.files) == {"vertices", "faces", "center", "scale"}


@pytest.mark.parametrize("name,kind,materials", [("duck", "texture", 1), ("fox", "texture", 1),
                                                 ("cesium_milk_truck", "atlas", 4)])
def test_shared_glbs_keep_their_appearance(name, kind, materials):
    path = SHARED_MESHES / name / f"{name}.glb"
    if not path.is_file():
        pytest.skip("shared meshes not present")
    m = load_mesh(path)
    app = m.metadata["wir3d_load"]["appearance"]
    assert app["kind"] == kind and len(app["materials"]) == materials and m.metadata["wir3d_load"]["textured"]
    if name == "cesium_milk_truck":
        mats = {x["name"]: x for x in app["materials"]}
        assert mats["glass"]["uses"] == "color" and mats["window_trim"]["uses"] == "color"
        assert mats["truck"]["uses"] == "image" and mats["wheels"]["image_size"] == [2048, 2048]
        # the scene graph's transforms are applied (README bbox), the wheels drawn twice
        lo, hi = m.vertices.min(0), m.vertices.max(0)
        assert np.allclose(lo, [-2.43, 0.0, -1.40], atol=0.01) and np.allclose(hi, [2.44, 2.58, 1.40], atol=0.01)
        assert len(m.faces) == 3624
        # the glass (baseColorFactor 0, 10, 5 of 255, linear) is a solid tile its vertices point at
        px = np.asarray(m.visual.material.image.convert("RGB"))
        H, W = px.shape[:2]
        colours = {tuple(px[int((1 - v) * H), int(u * W)]) for u, v in m.visual.uv}
        assert tuple(np.round(srgb_encode([0, 10 / 255, 5 / 255]) * 255).astype(int)) in colours
