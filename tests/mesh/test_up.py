"""``mesh.up``: CleanMesh rotates the file's up axis to +Y before everything else (pipeline/mesh/clean.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import up_pair
from pipeline.geometry.frame import Frame, up_rotation
from pipeline.mesh.clean import clean_mesh, write_clean_mesh
from pipeline.mesh.load import load_mesh


@pytest.mark.parametrize("up", ["z", "-z", "x", "-x", "-y"])
def test_clean_of_a_rotated_file_is_the_clean_of_its_y_up_copy(tmp_path, up):
    y_file, rotated = up_pair(tmp_path, up)
    ref = clean_mesh(y_file, remove_interior=False)   # the toy's buried part ends stay: every file vertex is kept
    got = clean_mesh(rotated, up=up, remove_interior=False)
    assert np.abs(got.vertices - ref.vertices).max() <= 1e-9
    assert np.array_equal(got.faces, ref.faces)
    assert np.abs(got.center - ref.center).max() <= 1e-9 and abs(got.scale - ref.scale) <= 1e-9
    # without the rotation the file would lie on its side: the frames really differ
    assert np.abs(clean_mesh(rotated, remove_interior=False).vertices - ref.vertices).max() > 0.1
    # normalised -> the file's own coordinates: every cleaned vertex is a vertex of the file (welding merged copies)
    file_v = np.unique(np.asarray(load_mesh(rotated).vertices, np.float64), axis=0)
    back = got.to_original(got.vertices)
    gap = np.linalg.norm(back[:, None, :] - file_v[None, :, :], axis=2).min(axis=1)
    assert len(file_v) == len(back) and gap.max() <= 1e-9
    assert np.array_equal(got.frame.matrix, up_rotation(up))


def test_the_rotation_is_recorded(tmp_path):
    _, rotated = up_pair(tmp_path, "z")
    res = clean_mesh(rotated, up="z")
    paths = write_clean_mesh(res, tmp_path / "out")
    meta = json.loads(paths["meta"].read_text())
    assert meta["up"] == "z" and meta["parameters"]["up"] == "z"
    assert np.array_equal(meta["rotation"], up_rotation("z"))
    frame = Frame.from_dict(meta["normalization"])
    assert np.array_equal(frame.matrix, up_rotation("z"))
    with np.load(paths["mesh_npz"]) as d:
        assert np.array_equal(d["rotation"], up_rotation("z"))


def test_y_up_records_no_rotation(tmp_path):
    y_file, _ = up_pair(tmp_path, "z")
    res = clean_mesh(y_file)
    assert res.rotation is None
    meta = json.loads(write_clean_mesh(res, tmp_path / "out")["meta"].read_text())
    assert meta["up"] == "y" and "rotation" not in meta["normalization"]
    with np.load(tmp_path / "out" / "mesh.npz") as d:
        assert "rotation" not in d.files


def test_a_keypoint_in_file_coordinates_lands_on_the_normalised_point(tmp_path):
    """``--keypoints`` files are in the file's own (here z-up) coordinates, points and vertex ids alike."""
    from pipeline.keypoints.files import load_keypoints

    y_file, rotated = up_pair(tmp_path, "z")
    ref, got = clean_mesh(y_file), clean_mesh(rotated, up="z")
    file_v = np.asarray(load_mesh(rotated).vertices, np.float64)
    ids = [0, 17, 101]
    (tmp_path / "points.json").write_text(json.dumps(file_v[ids].tolist()))
    (tmp_path / "ids.json").write_text(json.dumps({"vertices": ids}))
    y_v = np.asarray(load_mesh(y_file).vertices, np.float64)[ids]           # the same points of the y-up copy
    expected = (y_v - ref.center) / ref.scale                               # ... in its normalised frame
    for name in ("points.json", "ids.json"):
        kp = load_keypoints(tmp_path / name, got.frame, mesh=rotated).double().numpy()
        assert np.abs(kp - expected).max() < 1e-6, name                     # float32 keypoints
        # each lands on a vertex of the cleaned mesh (they are vertices of the file)
        assert np.linalg.norm(got.vertices[None] - kp[:, None], axis=2).min(axis=1).max() < 1e-6
