"""Evidence from real Blender renders: the ``freestyle_visible`` kind of the worker, a cube's 12 edges
come out as stable evidence, a sphere's silhouette does not."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from pipeline.evidence.renders import load_cameras, load_line_ink, load_visible_ink
from pipeline.evidence.stability import build_evidence
from pipeline.geometry.cameras import make_camera
from pipeline.render import RenderSettings, render_views

pytestmark = pytest.mark.slow

RES = 128
HALF = 1.0 / np.sqrt(3.0)               # half side of the cube scaled into the unit sphere
# 16 views, two rings, none looking straight at a face (edges would be seen exactly edge-on).
VIEWS = [(e, 20.0 + 45.0 * k + (22.5 if e > 30 else 0.0)) for e in (20.0, 45.0) for k in range(8)]
SETTINGS = RenderSettings(res=RES, line_width_px=1.3, hidden_lines=True, freestyle_samples=8)


def mesh_npz(path, mesh):
    np.savez(path, vertices=np.asarray(mesh.vertices, np.float64), faces=np.asarray(mesh.faces, np.int64))
    return path


@pytest.fixture(scope="module")
def shapes(tmp_path_factory):
    trimesh = pytest.importorskip("trimesh")
    root = tmp_path_factory.mktemp("evidence")
    cams = [make_camera(e, a, res=RES) for e, a in VIEWS]
    box = trimesh.creation.box(extents=(2, 2, 2))
    box.vertices *= HALF
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    out = {"cams": cams}
    for name, m in (("cube", box), ("sphere", sphere)):
        npz = mesh_npz(root / f"{name}.npz", m)
        render_views(npz, cams, root / name, settings=SETTINGS, kinds=("freestyle", "depth", "freestyle_visible"),
                     timeout_s=300)
        out[name] = root / name
        out[name + "_npz"] = npz
    out["root"] = root
    return out


def test_freestyle_visible_kind(shapes):
    d = shapes["cube"]
    n = len(VIEWS)
    assert sorted(p.name for p in (d / "freestyle_visible").iterdir()) == [f"{i:04d}.png" for i in range(n)]
    assert json.loads((d / "cameras.json").read_text())["kinds"] == ["freestyle", "depth", "freestyle_visible"]
    assert len(load_cameras(d)) == n
    hidden, visible = load_line_ink(d, "freestyle"), load_visible_ink(d)
    assert visible.shape == hidden.shape == (n, 1, RES, RES) and visible.dtype == np.float32
    for i in range(n):
        # The cube's 3 hidden edges are only in the hidden-line drawing; visible lines are a subset.
        assert hidden[i].sum() > 1.15 * visible[i].sum(), i
        assert (visible[i] > 0.5)[hidden[i] < 0.05].mean() < 0.01
        assert Image.open(d / "freestyle_visible" / f"{i:04d}.png").mode == "L"


def test_other_kinds_unchanged_by_the_visible_pass(shapes, tmp_path):
    """The same views rendered without freestyle_visible give pixel-identical Freestyle and depth."""
    cams = shapes["cams"][:3]
    render_views(shapes["cube_npz"], cams, tmp_path / "alone", settings=SETTINGS, kinds=("freestyle", "depth"),
                 timeout_s=300)
    for i in range(len(cams)):
        a = np.asarray(Image.open(tmp_path / "alone" / "freestyle" / f"{i:04d}.png"))
        b = np.asarray(Image.open(shapes["cube"] / "freestyle" / f"{i:04d}.png"))
        assert np.array_equal(a, b), i
        assert np.array_equal(np.load(tmp_path / "alone" / "depth" / f"{i:04d}.npy"),
                              np.load(shapes["cube"] / "depth" / f"{i:04d}.npy"))
    # With hidden lines off, the two line kinds are the same drawing.
    vis = RenderSettings(res=RES, line_width_px=1.3, hidden_lines=False, freestyle_samples=8)
    render_views(shapes["cube_npz"], cams, tmp_path / "vis", settings=vis, kinds=("freestyle", "freestyle_visible"),
                 timeout_s=300)
    for i in range(len(cams)):
        a = np.asarray(Image.open(tmp_path / "vis" / "freestyle" / f"{i:04d}.png"))
        b = np.asarray(Image.open(tmp_path / "vis" / "freestyle_visible" / f"{i:04d}.png"))
        c = np.asarray(Image.open(shapes["cube"] / "freestyle_visible" / f"{i:04d}.png"))
        assert np.array_equal(a, b) and np.array_equal(b, c), i


def edge_distance(p: np.ndarray) -> np.ndarray:
    """Distance of points on / near the cube's surface to its nearest edge."""
    a = np.sort(np.abs(p), axis=1)
    return np.hypot(HALF - a[:, 1], HALF - a[:, 2])


def test_cube_edges_are_stable_evidence(shapes):
    ev = build_evidence(shapes["cube"])
    p, s = ev["points"].astype(np.float64), ev["stability"]
    assert 1000 < len(p) < 20000
    assert np.abs(p).max() < HALF + 0.02                         # on the cube
    near = edge_distance(p) < 0.02
    assert near.mean() > 0.4
    assert np.median(s[near]) > 0.6, np.median(s[near])
    # All 12 edges carry stable evidence along most of their length.
    for axis in range(3):
        o = [i for i in range(3) if i != axis]
        for sx in (-1, 1):
            for sy in (-1, 1):
                m = near & (s > 0.6) & (np.sign(p[:, o[0]]) == sx) & (np.sign(p[:, o[1]]) == sy)
                m &= np.abs(p[:, axis]) < HALF - 0.03
                bins = np.unique(np.floor((p[m, axis] + HALF) / (2 * HALF) * 10))
                assert len(bins) >= 6, (axis, sx, sy, bins)      # >= 6 of 10 tenths of the edge
    # Points away from the edges (grazing lifts onto faces) are not stable.
    assert np.median(s[~near]) < 0.3


def test_sphere_silhouette_is_not_stable(shapes):
    ev = build_evidence(shapes["sphere"])
    p, s = ev["points"].astype(np.float64), ev["stability"]
    assert len(p) > 500
    assert np.abs(np.linalg.norm(p, axis=1) - 1.0).max() < 0.03   # on the sphere
    assert np.median(s) < 0.3, np.median(s)
    assert (s > 0.6).mean() < 0.1
