"""Hidden interiors (pipeline/mesh/interior.py) and their removal by the clean stage, on procedural geometry."""

from __future__ import annotations

import json

import numpy as np
import trimesh
from PIL import Image

from pipeline.config import load_config
from pipeline.errors import collect_warnings
from pipeline.mesh.clean import clean_mesh
from pipeline.mesh.interior import fibonacci_directions, find_hidden_faces
from pipeline.mesh.procedural import write_obj, write_textured_obj
from pipeline.stages.clean import STAGE
from pipeline.stages.registry import StageContext, run_stage
from procedural_parts import box, box_in_box, chair, join  # noqa: F401


def area(V, F) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)


def test_fibonacci_directions_are_unit_and_every_prefix_is_spread():
    d = fibonacci_directions(512)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert len(np.unique(np.round(d, 9), axis=0)) == 512
    for k in (8, 64):  # a prefix covers both hemispheres of every axis
        assert (d[:k].max(0) > 0.5).all() and (d[:k].min(0) < -0.5).all()


def test_box_inside_a_closed_box_loses_exactly_the_inner_box():
    V, F, part = box_in_box()
    res = find_hidden_faces(V, F)
    np.testing.assert_array_equal(res.hidden, part == 1)
    a = area(V, F)
    assert res.area_fraction == np.float64(a[part == 1].sum() / a.sum())
    again = find_hidden_faces(V, F)                       # deterministic
    np.testing.assert_array_equal(again.hidden, res.hidden)
    assert again.rays == res.rays
    # a tiny budget still runs the first level (centroids), which here decides the same
    low = find_hidden_faces(V, F, ray_budget=100)
    assert [lv[0] for lv in low.levels] == ["centroid"]
    np.testing.assert_array_equal(low.hidden, part == 1)


def test_open_cups_keep_every_face_inside_included():
    V, F = box([-0.5, 0, -0.5], [0.5, 1, 0.5])
    m = trimesh.Trimesh(V, F, process=False).subdivide()        # 48 faces, the inside floor in 8 pieces
    top = m.face_normals[:, 1] > 0.9
    res = find_hidden_faces(m.vertices, m.faces[~top])
    assert len(res.hidden) == 40 and not res.hidden.any()
    # a deep cylinder open at the top: its floor is seen only within about 22 degrees of straight down
    cyl = trimesh.creation.cylinder(radius=0.3, height=1.5, sections=24)
    keep = ~(cyl.face_normals[:, 2] > 0.9)
    res = find_hidden_faces(cyl.vertices, cyl.faces[keep])
    assert not res.hidden.any()


def test_single_sided_and_double_sided_sheets_are_kept():
    g = np.linspace(-1, 1, 6)
    x, z = np.meshgrid(g, g)
    V = np.c_[x.ravel(), 0.1 * np.sin(3 * x.ravel()), z.ravel()]
    i = np.arange(25).reshape(5, 5) + np.arange(5)[:, None]
    F = np.concatenate([np.c_[i.ravel(), i.ravel() + 1, i.ravel() + 6], np.c_[i.ravel() + 1, i.ravel() + 7, i.ravel() + 6]])
    assert not find_hidden_faces(V, F).hidden.any()
    both = np.concatenate([F, F[:, ::-1]])                # every triangle with both windings (a CAD sheet)
    assert not find_hidden_faces(V, both).hidden.any()


def test_interpenetrating_chair_loses_only_the_buried_leg_tops():
    V, F, part = chair()
    res = find_hidden_faces(V, F)
    c = V[F].mean(1)
    leg_top = (part > 0) & np.isclose(c[:, 1], 0.5) & np.isclose(V[F][:, :, 1], 0.5).all(1)
    assert leg_top.sum() == 8
    # every other face shows some part: the seat bottom around the legs, the legs below the seat
    np.testing.assert_array_equal(res.hidden, leg_top)


def _write_box_in_box(tmp_path):
    V, F, part = box_in_box()
    return write_obj(tmp_path / "boxes.obj", V, [(None, F, None)]), part


def test_clean_mesh_removes_the_interior_and_unused_vertices(tmp_path, capsys):
    path, part = _write_box_in_box(tmp_path)
    with collect_warnings() as seen:
        r = clean_mesh(path)
    assert len(r.faces) == 12 and len(r.vertices) == 8            # the outer box, nothing unused
    np.testing.assert_allclose(np.linalg.norm(r.vertices, axis=1), 1.0)  # normalised on what is kept
    it = r.meta["interior"]
    assert it["faces_removed"] == 12 and it["vertices_removed"] == 8
    assert abs(it["area_fraction"] - 2.08 / 26.08) < 1e-6 and it["seconds"] >= 0
    assert r.meta["counts_after"]["faces"] == 12 and r.meta["parameters"]["remove_interior"] is True
    assert len(seen.messages) == 1 and "removed 12 interior faces" in seen.messages[0]
    assert r.meta["warnings"] == seen.messages
    assert capsys.readouterr().err.count("wir3d: warning:") == 1
    kept = clean_mesh(path, remove_interior=False)
    assert len(kept.faces) == 24 and kept.meta["interior"] is None
    assert kept.meta["parameters"]["remove_interior"] is False


def test_textured_interior_removal_keeps_uvs_with_their_vertices(tmp_path):
    V, F, part = box_in_box()
    uv = np.c_[(V[:, 0] + 1) / 2, (V[:, 1] * 0.7 + V[:, 2] * 0.3 + 1) / 2]    # one UV per position
    img = Image.fromarray(np.full((8, 8, 3), 200, np.uint8))
    r = clean_mesh(write_textured_obj(tmp_path, "tex", V, F, uv, img))
    assert r.textured and len(r.faces) == 12 and r.uv.shape == (len(r.vertices), 2)
    back = r.to_original(r.vertices)
    np.testing.assert_allclose(r.uv, np.c_[(back[:, 0] + 1) / 2, (back[:, 1] * 0.7 + back[:, 2] * 0.3 + 1) / 2],
                               atol=1e-6)


def test_clean_stage_records_the_removal_and_the_warning(tmp_path):
    path, _ = _write_box_in_box(tmp_path)
    cfg = load_config("smoke")
    assert cfg.mesh.remove_interior is True
    out = tmp_path / "clean"
    out.mkdir()
    info = run_stage(STAGE, StageContext(cfg=cfg, out=out, inputs={}, mesh=str(path)), {})
    meta = json.loads((out / "mesh_meta.json").read_text())
    assert meta["interior"]["faces_removed"] == 12 and meta["counts_after"]["faces"] == 12
    assert len(info["warnings"]) == 1 and "12 interior faces" in info["warnings"][0]
    np.testing.assert_array_equal(np.load(out / "render_mesh.npz")["faces"], np.load(out / "mesh.npz")["faces"])
    cfg_off = load_config("smoke", {"mesh.remove_interior": False})
    out2 = tmp_path / "clean_off"
    out2.mkdir()
    info = run_stage(STAGE, StageContext(cfg=cfg_off, out=out2, inputs={}, mesh=str(path)), {})
    assert json.loads((out2 / "mesh_meta.json").read_text())["counts_after"]["faces"] == 24
    assert info["warnings"] == []


def test_one_closed_surface_skips_the_ray_casts(tmp_path, monkeypatch):
    """A scan or a sculpture (one closed component) has no inside: it keeps every face without a ray cast, while
    two closed boxes (one inside the other) are still searched."""
    import trimesh

    import pipeline.mesh.clean as clean

    calls = []
    real = clean.find_hidden_faces
    monkeypatch.setattr(clean, "find_hidden_faces", lambda V, F: calls.append(len(F)) or real(V, F))
    ball = trimesh.creation.icosphere(subdivisions=3)
    path = write_obj(tmp_path / "ball.obj", ball.vertices, [(None, ball.faces, None)])
    r = clean_mesh(path)
    assert calls == [] and len(r.faces) == len(ball.faces)
    assert r.meta["interior"]["faces_removed"] == 0 and "closed" in r.meta["interior"]["skipped"]
    boxes, _ = _write_box_in_box(tmp_path)
    assert len(clean_mesh(boxes).faces) == 12 and calls == [24]


def test_the_edges_the_removal_opens_are_recorded_and_written(tmp_path):
    """The leg tops of the procedural chair are removed: their 16 rim edges (4 per leg) are recorded as cut edges
    (new borders of the kept faces, at the seat's mid-plane), written to mesh.npz and the render copy; a removal
    that opens nothing (a box inside a box) records none."""
    from pipeline.mesh.clean import write_clean_mesh

    V, F, _ = chair()
    r = clean_mesh(write_obj(tmp_path / "chair.obj", V, [(None, F, None)]))
    assert r.meta["interior"]["faces_removed"] == 8 and r.meta["interior"]["edges_opened"] == 16
    cut = r.cut_edges
    assert cut.shape == (16, 2)
    np.testing.assert_allclose(r.to_original(r.vertices[cut.ravel()])[:, 1], 0.5, atol=1e-9)  # leg-top rims
    # independent check: each is an edge of exactly one kept face (a border the removal opened)
    e = np.sort(r.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    keys, counts = np.unique(e[:, 0] * len(r.vertices) + e[:, 1], return_counts=True)
    mine = np.sort(cut, axis=1)
    assert (counts[np.searchsorted(keys, mine[:, 0] * len(r.vertices) + mine[:, 1])] == 1).all()
    out = write_clean_mesh(r, tmp_path / "clean")
    for name in ("mesh_npz", "render_mesh_npz"):
        with np.load(out[name]) as d:
            np.testing.assert_array_equal(d["cut_edges"], cut)
    path, _ = _write_box_in_box(tmp_path)
    boxes = clean_mesh(path)
    assert boxes.meta["interior"]["faces_removed"] == 12 and boxes.cut_edges is None
