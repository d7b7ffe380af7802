"""Keypoint files: a JSON list of points, {"vertices": [ids]} of the mesh file, a .npy (K, 3) array; every
bad file is one InputError line naming the file."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pipeline.errors import InputError
from pipeline.keypoints.files import load_keypoints, mesh_file_vertices, read_keypoint_file
from pipeline.geometry.frame import Frame

OBJ = "# a tetrahedron\nv 0 0 0\nv 2 0 0\nvt 0 0\nv 0 2 0\nv 0 0 2 0.5 0.5 0.5\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n"


def test_json_list_npy_and_vertex_ids_give_the_same_points(tmp_path):
    mesh = tmp_path / "t.obj"
    mesh.write_text(OBJ)
    pts = [[2.0, 0.0, 0.0], [0.0, 0.0, 2.0]]
    (tmp_path / "a.json").write_text(json.dumps(pts))
    np.save(tmp_path / "b.npy", np.asarray(pts))
    (tmp_path / "c.json").write_text(json.dumps({"vertices": [1, 3]}))
    want = (torch.tensor(pts) - 1.0) / 2.0
    for name in ("a.json", "b.npy", "c.json"):
        kp = load_keypoints(tmp_path / name, Frame((1.0, 1.0, 1.0), 2.0), mesh=mesh)
        assert kp.dtype == torch.float32 and torch.allclose(kp, want), name
    assert np.allclose(mesh_file_vertices(mesh), [[0, 0, 0], [2, 0, 0], [0, 2, 0], [0, 0, 2]])
    # without the mesh a vertex-id file is validated only
    assert torch.isnan(load_keypoints(tmp_path / "c.json", Frame((0, 0, 0), 1.0))).all()
    assert read_keypoint_file(tmp_path / "c.json")[1].tolist() == [1, 3]
    np.save(tmp_path / "i.npy", np.arange(6, dtype=np.int32).reshape(2, 3))
    assert load_keypoints(tmp_path / "i.npy", Frame((0, 0, 0), 1.0)).shape == (2, 3)


def test_vertex_ids_of_another_format_follow_the_file_order(tmp_path):
    import trimesh

    m = trimesh.creation.box()
    m.export(tmp_path / "box.ply")
    kp = load_keypoints(_w(tmp_path / "k.json", json.dumps({"vertices": [0, 7]})), Frame((0, 0, 0), 1.0), mesh=tmp_path / "box.ply")
    assert np.allclose(kp.numpy(), np.asarray(m.vertices)[[0, 7]])


def _w(path, text):
    path.write_text(text)
    return path


@pytest.mark.parametrize("name,content,needle", [
    ("k.json", '{"points": [[1, 2, 3]]}', "JSON list"),
    ("k.json", '{"vertices": "all"}', "list of vertex ids"),
    ("k.json", '{"vertices": [0, -1]}', "vertex id 1"),
    ("k.json", '{"vertices": [0, 1.5]}', "vertex id 1"),
    ("k.json", '{"vertices": [0, 9]}', "out of range"),
    ("k.json", "[[1, 2]]", "entry 0"),
    ("k.npy", None, "shape (2, 2)"),
    ("k.npy", "nan", "not finite"),
    ("k.npy", "junk", "not a readable .npy"),
])
def test_bad_files_are_one_input_error_line(tmp_path, name, content, needle):
    mesh = _w(tmp_path / "t.obj", OBJ)
    f = tmp_path / name
    if name.endswith(".npy"):
        if content is None:
            np.save(f, np.zeros((2, 2)))
        elif content == "nan":
            np.save(f, np.array([[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]))
        else:
            f.write_text(content)
    else:
        f.write_text(content)
    with pytest.raises(InputError) as e:
        load_keypoints(f, Frame((0, 0, 0), 1.0), mesh=mesh)
    msg = str(e.value)
    assert needle in msg and "\n" not in msg and str(f) in msg
