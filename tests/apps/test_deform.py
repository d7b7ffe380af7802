"""Curve-handle deformation: the skinning formula, its two defining properties, edits and their files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.apps.deform import Skinning, curve_basis, write_deformed_obj
from pipeline.apps.edits import Edit, apply_edits, load_edits, parse_edits
from pipeline.apps.settings import DeformConfig
from pipeline.errors import InputError
from pipeline.geometry.frame import Frame


def _sphere(radius: float = 0.8, subdivisions: int = 3):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return np.asarray(m.vertices), np.asarray(m.faces)


def _curves_at(points: np.ndarray, length: float = 0.2, seed: int = 0) -> np.ndarray:
    """Short random curves (n, 4, 3) starting at ``points`` (n, 3)."""
    g = np.random.default_rng(seed)
    steps = g.normal(size=(len(points), 3, 3)) * length / 3
    return np.concatenate([points[:, None], points[:, None] + np.cumsum(steps, axis=1)], axis=1)


def test_weights_are_the_softmax_over_the_top_k_points():
    V, _ = _sphere(subdivisions=1)
    C = _curves_at(V[:4] * 1.02)
    st = DeformConfig(tau=0.01, top_k=10, samples_per_curve=8)
    skin = Skinning.build(V, C, st)
    P = np.einsum("sk,nkd->nsd", curve_basis(8), C).reshape(-1, 3)
    for v in (0, 5, 17):
        d2 = ((P - V[v]) ** 2).sum(1)
        top = np.argsort(d2)[:10]
        w = np.exp(-(d2[top] - d2[top].min()) / 0.01)
        w /= w.sum()
        assert sorted(skin.index[v].tolist()) == sorted(top.tolist())
        got = dict(zip(skin.index[v].tolist(), skin.weight[v].tolist()))
        assert np.allclose([got[j] for j in top], w, atol=1e-12)
    assert np.allclose(skin.weight.sum(axis=1), 1.0)


def test_moving_every_curve_by_one_vector_moves_every_vertex_by_it():
    V, _ = _sphere()
    C = _curves_at(V[::40] * 1.01, seed=1)
    skin = Skinning.build(V, C)
    offset = np.array([0.13, -0.07, 0.21])
    assert np.allclose(skin.deform(C + offset), V + offset, atol=1e-12)
    # the same as edits: one 4x4 translation per curve, in original coordinates
    center, scale = [1.0, 2.0, 3.0], 4.0
    m = np.eye(4)
    m[:3, 3] = offset * scale
    edits = [Edit(curve=i, matrix=tuple(map(tuple, m))) for i in range(len(C))]
    assert np.allclose(skin.deform(apply_edits(C, edits, Frame(center, scale))), V + offset, atol=1e-12)


def test_an_edit_of_one_curve_leaves_far_vertices_where_they_were():
    V, _ = _sphere()
    C = _curves_at(V[::12] * 1.01, seed=2)        # curves all over the sphere
    skin = Skinning.build(V, C)
    edited = C.copy()
    edited[0, 1] += [0.0, 0.2, 0.0]              # move one control point of one front curve
    moved = np.linalg.norm(skin.deform(edited) - V, axis=1)
    P0 = np.einsum("sk,kd->sd", curve_basis(32), C[0])
    dist = np.min(np.linalg.norm(V[:, None] - P0[None], axis=-1), axis=1)
    assert moved[dist > 0.5].max() == 0.0        # far vertices: exactly where they were
    assert moved[dist < 0.05].max() > 0.01       # near ones follow the curve
    assert moved.max() <= 0.2 + 1e-12            # no vertex moves more than the handle


def test_session_updates_match_the_full_deformation():
    V, _ = _sphere()
    C = _curves_at(V[::60] * 1.01, seed=3)
    skin = Skinning.build(V, C)
    session = skin.session()
    edited = C.copy()
    for c, j, d in ((0, 1, [0.1, 0, 0]), (3, 3, [0, -0.05, 0.02]), (0, 2, [0, 0, 0.1])):
        edited[c, j] += d
        session.set_curve(c, edited[c])
    assert np.allclose(session.vertices, skin.deform(edited), atol=1e-12)


def test_matrix_and_position_edits_in_original_coordinates():
    C = _curves_at(np.array([[0.1, 0.2, 0.3], [-0.4, 0.0, 0.2]]), seed=4)
    center, scale = np.array([5.0, -1.0, 2.0]), 3.0
    a = np.deg2rad(30)
    R = np.array([[np.cos(a), 0, np.sin(a), 1.0], [0, 1, 0, 0.5], [-np.sin(a), 0, np.cos(a), 0.0], [0, 0, 0, 1]])
    out = apply_edits(C, [Edit(curve=1, matrix=tuple(map(tuple, R))),
                          Edit(curve=0, control_point=2, position=(7.0, 0.0, 1.0))], Frame(center, scale))
    orig1 = C[1] * scale + center
    assert np.allclose(out[1] * scale + center, orig1 @ R[:3, :3].T + R[:3, 3])
    assert np.allclose(out[0, 2] * scale + center, [7.0, 0.0, 1.0])
    assert np.allclose(out[0, [0, 1, 3]], C[0, [0, 1, 3]])


@pytest.mark.parametrize("data,needle", [
    ({"curve": 0}, "expected a JSON list"),
    ([3], "expected an object"),
    ([{"curve": 0, "control_point": 1, "position": [0, 0, 0], "scale": 2}], "unknown key(s) scale"),
    ([{"curve": 5, "control_point": 1, "position": [0, 0, 0]}], "curve must be an integer in 0..4"),
    ([{"curve": True, "control_point": 1, "position": [0, 0, 0]}], "curve must be an integer"),
    ([{"curve": 0, "control_point": 4, "position": [0, 0, 0]}], "control_point must be 0, 1, 2 or 3"),
    ([{"curve": 0, "control_point": 1, "position": [0, 0]}], "position must be [x, y, z]"),
    ([{"curve": 0, "control_point": 1, "position": [0, float("nan"), 0]}], "position must be [x, y, z]"),
    ([{"curve": 0, "position": [0, 0, 0], "matrix": np.eye(4).tolist()}], "either a matrix or a control_point"),
    ([{"curve": 0}], "either a matrix or a control_point"),
    ([{"curve": 0, "matrix": np.eye(4)[:3].tolist()}], "matrix must be 4 rows of 4"),
    ([{"curve": 0, "matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1]]}], "must be affine"),
])
def test_bad_edits_are_one_clear_error(data, needle):
    with pytest.raises(InputError) as e:
        parse_edits(data, n_curves=5)
    assert needle in str(e.value) and "\n" not in str(e.value)


def test_edit_files(tmp_path):
    good = tmp_path / "edit.json"
    good.write_text(json.dumps([{"curve": 1, "control_point": 0, "position": [1, 2, 3]},
                                {"curve": 0, "matrix": np.eye(4).tolist()}]))
    edits = load_edits(good, 2)
    assert edits[0] == Edit(curve=1, control_point=0, position=(1.0, 2.0, 3.0)) and edits[1].matrix is not None
    assert [e.to_json()["curve"] for e in edits] == [1, 0]
    with pytest.raises(InputError, match="edit file not found"):
        load_edits(tmp_path / "none.json", 2)
    (tmp_path / "bad.json").write_text("[{")
    with pytest.raises(InputError, match="not valid JSON"):
        load_edits(tmp_path / "bad.json", 2)


def test_deformed_obj_keeps_uvs_and_texture(tmp_path):
    import trimesh
    from PIL import Image

    V, F = _sphere(subdivisions=1)
    uv = np.column_stack([V[:, 0] * 0.5 + 0.5, V[:, 1] * 0.5 + 0.5])
    Image.new("RGB", (8, 8), (200, 30, 30)).save(tmp_path / "tex.png")
    path = write_deformed_obj(tmp_path / "out", V * 2.0 + 1.0, F, uv, tmp_path / "tex.png")
    m = trimesh.load(path, process=False)
    assert np.allclose(m.vertices, V * 2.0 + 1.0, atol=1e-6) and np.array_equal(m.faces, F)
    assert np.allclose(m.visual.uv, uv, atol=1e-6)
    assert m.visual.material.image is not None and m.visual.material.image.size == (8, 8)
