"""Levelling a tilted ground (pipeline/mesh/ground.py) and its place in CleanMesh: the frame still maps the cleaned
mesh back onto the file."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from pipeline.mesh.clean import clean_mesh
from pipeline.mesh.ground import ground_rotation


def _rot_x(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])


def _scene(tilt_deg: float) -> trimesh.Trimesh:
    """A sheet (the bench of a scan, 2 x 2, open) with two boxes on it, tilted about x by ``tilt_deg``."""
    g = np.linspace(-1.0, 1.0, 21)
    x, z = np.meshgrid(g, g)
    grid = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], axis=1)
    q = np.arange(21 * 21).reshape(21, 21)[:-1, :-1].ravel()
    tris = np.concatenate([np.stack([q, q + 21, q + 1], 1), np.stack([q + 1, q + 21, q + 22], 1)])
    bench = trimesh.Trimesh(grid, tris)
    a = trimesh.creation.box(extents=(0.4, 0.3, 0.3))
    a.apply_translation((0.4, 0.15, -0.2))
    b = trimesh.creation.box(extents=(0.2, 0.5, 0.2))
    b.apply_translation((-0.5, 0.25, 0.4))
    m = trimesh.util.concatenate([bench, a, b])
    m.vertices = m.vertices @ _rot_x(tilt_deg).T
    return m


@pytest.mark.parametrize("tilt", [12.0, 30.0, -25.0])
def test_a_tilted_bench_is_levelled(tilt):
    m = _scene(tilt)
    R, rec = ground_rotation(np.asarray(m.vertices), np.asarray(m.faces), 0.25)
    assert rec["levelled"] and rec["share"] >= 0.25 and rec["tilt_deg"] == pytest.approx(abs(tilt), abs=1.0)
    assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    up = R @ (_rot_x(tilt) @ np.array([0.0, 1.0, 0.0]))       # the bench's normal after levelling
    assert np.degrees(np.arccos(np.clip(up[1], -1, 1))) < 1.0


@pytest.mark.parametrize("tilt,share", [(2.0, 0.25), (60.0, 0.25), (30.0, 0.0), (30.0, 0.9)])
def test_a_level_ground_a_wall_or_a_small_plane_is_left_as_it_is(tilt, share):
    m = _scene(tilt)
    R, rec = ground_rotation(np.asarray(m.vertices), np.asarray(m.faces), share)
    assert R is None and (rec is None) == (share == 0)


def test_a_closed_shape_has_no_ground():
    s = trimesh.creation.icosphere(subdivisions=3)
    R, rec = ground_rotation(np.asarray(s.vertices) @ _rot_x(20.0).T, np.asarray(s.faces), 0.25)
    assert R is None and rec["share"] < 0.25


def test_clean_mesh_levels_the_scene_and_its_frame_maps_back_to_the_file(tmp_path):
    m = _scene(20.0)
    path = tmp_path / "bench.obj"
    m.export(path)
    res = clean_mesh(path, remove_interior=False)
    assert res.meta["ground"]["levelled"] and any("levelled" in w for w in res.meta["warnings"])
    # the frame maps the cleaned vertices back onto the file's (the same bounding box), and the bench's
    # vertices (the file's first 21 x 21) lie level in the normalised frame
    back = res.to_original(res.vertices)
    assert np.abs(trimesh.Trimesh(back, res.faces, process=False).bounds - m.bounds).max() < 1e-6
    on_bench = np.linalg.norm(back[:, None] - np.asarray(m.vertices)[None, : 21 * 21], axis=2).min(axis=1) < 1e-6
    assert on_bench.sum() >= 21 * 21 and np.ptp(res.vertices[on_bench, 1]) < np.tan(np.radians(1.0))
    flat = clean_mesh(path, remove_interior=False, ground_share=0.0)
    assert flat.meta["ground"] is None and flat.rotation is None
