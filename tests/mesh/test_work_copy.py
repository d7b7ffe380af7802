"""The decimated work copy of scan-sized meshes (``mesh.work_faces``): made above the threshold, not at or below it
(where every array is the old path's), written and found through the config. Keypoints on it:
tests/keypoints/test_stage.py."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from pipeline.config import load_config
from pipeline.mesh.clean import clean_mesh
from pipeline.stages.clean import STAGE as CLEAN, WORK_MESH, load_work_mesh
from pipeline.stages.registry import StageContext


def _sphere_obj(path, subdivisions: int = 4):
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)  # 5120 faces at 4
    V = np.asarray(m.vertices) * [1.0, 0.8, 0.6]  # an ellipsoid: curvature varies
    path.write_text("".join(f"v {x:.9f} {y:.9f} {z:.9f}\n" for x, y, z in V)
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in m.faces))
    return path


def _surface_distance(V, F, points) -> np.ndarray:
    import open3d as o3d

    from pipeline.geometry.distance import raycasting_scene

    return raycasting_scene(V, F).compute_distance(o3d.core.Tensor(np.asarray(points, np.float32))).numpy()


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    return _sphere_obj(tmp_path_factory.mktemp("work") / "ellipsoid.obj")


def test_at_or_below_work_faces_nothing_changes(sphere):
    kw = dict(decimate_above=1000, decimate_target=500, remove_interior=False)
    old = clean_mesh(sphere, work_faces=None, **kw)
    new = clean_mesh(sphere, work_faces=len(old.faces), **kw)  # at the threshold: the old path
    assert new.work_vertices is None and "work_mesh" not in new.meta
    for a in ("vertices", "faces", "render_vertices", "render_faces"):
        assert np.array_equal(getattr(old, a), getattr(new, a)), a
    drop = ("seconds", "timings")
    assert {k: v for k, v in old.meta.items() if k not in drop} == {k: v for k, v in new.meta.items() if k not in drop}


def test_above_work_faces_a_work_copy_near_the_full_surface(sphere):
    r = clean_mesh(sphere, decimate_above=1000, decimate_target=500, remove_interior=False,
                   work_faces=2000, work_target=800)
    assert len(r.faces) == 5120 and len(r.work_triangles) == 800 and len(r.render_faces) == 500
    assert r.meta["work_mesh"]["faces"] == 800 and "work_copy" in r.meta["timings"]
    assert r.meta["parameters"]["work_faces"] == 2000
    d = _surface_distance(r.vertices, r.faces, r.work_vertices)
    assert d.max() < 0.02  # unit sphere frame; the full mesh's edges are ~0.04


def test_the_clean_stage_writes_and_finds_the_work_copy_through_the_config(tmp_path, sphere):
    folders = {}
    for name, over in (("default", {}), ("tiny", {"mesh.work_faces": 2000, "mesh.work_target": 800})):
        out = tmp_path / name
        out.mkdir()
        cfg = load_config("smoke", {"mesh.remove_interior": False, **over})
        CLEAN.run(StageContext(cfg=cfg, out=out, inputs={}, mesh=sphere))
        folders[name] = out
    assert not (folders["default"] / WORK_MESH).exists()
    V, F, is_work = load_work_mesh(folders["default"])
    with np.load(folders["default"] / "mesh.npz") as d:
        assert not is_work and np.array_equal(V, d["vertices"]) and np.array_equal(F, d["faces"])
    V, F, is_work = load_work_mesh(folders["tiny"])
    assert is_work and len(F) == 800
    assert json.loads((folders["tiny"] / "mesh_meta.json").read_text())["work_mesh"]["faces"] == 800
