"""Mesh cleanup stage: validation errors, repairs with counts, textures, scenes, outputs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from conftest import SHARED_MESHES, TEXTURED, mesh_names
from conftest import shared_mesh as shared
from pipeline.errors import UserError
from pipeline.mesh.clean import CleanResult, clean_mesh, write_clean_mesh
from pipeline.mesh.load import load_mesh
from pipeline.mesh.topology import topology_stats

ALL_SHARED = mesh_names()


# --- an independent reading of an OBJ file (numpy / scipy, no pymeshlab, none of pipeline.mesh) ------

def raw_obj(path: Path) -> dict:
    """Counts of an OBJ as stored: 'v' and 'vt' lines, polygons fan-triangulated, groups, mtllib names."""
    v, tris, n_vt, groups, libs = [], [], 0, set(), []
    for line in Path(path).read_text(errors="replace").splitlines():
        p = line.split()
        if not p:
            continue
        if p[0] == "v":
            v.append([float(x) for x in p[1:4]])
        elif p[0] == "vt":
            n_vt += 1
        elif p[0] == "g":
            groups.add(" ".join(p[1:]))
        elif p[0] == "mtllib":
            libs += p[1:]
        elif p[0] == "f":
            idx = [int(c.split("/")[0]) for c in p[1:]]
            idx = [i - 1 if i > 0 else len(v) + i for i in idx]
            tris += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
    return {"V": np.asarray(v), "F": np.asarray(tris, dtype=np.int64), "vt": n_vt, "groups": groups,
            "mtllibs": libs}


def expected_cleanup(path: Path, tol: float = 1e-6) -> dict:
    """What the cleanup must find, derived from the raw file: unreferenced vertices, exact duplicate
    positions, vertices closer than ``tol`` x bbox diagonal (union-find over close pairs), faces left
    once those are welded and degenerate / duplicate (either winding) faces dropped, and the
    non-manifold edges (more than two faces) of what is left."""
    raw = raw_obj(path)
    V, F = raw["V"], raw["F"]
    used = np.unique(F)
    _, exact = np.unique(V, axis=0, return_inverse=True)
    exact = exact.reshape(-1)
    diag = float(np.linalg.norm(V[used].max(0) - V[used].min(0)))
    pairs = cKDTree(V[used]).query_pairs(tol * diag, output_type="ndarray").reshape(-1, 2)
    n = len(V)   # graph: vertex i -- position node n + exact[i], and close pairs among vertices
    rows = np.r_[np.arange(n), used[pairs[:, 0]]]
    cols = np.r_[n + exact, used[pairs[:, 1]]]
    _, label = connected_components(coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(2 * n, 2 * n)),
                                    directed=False)
    W = label[:n][F]
    keep = (W[:, 0] != W[:, 1]) & (W[:, 1] != W[:, 2]) & (W[:, 0] != W[:, 2])
    tri = np.unique(np.sort(W[keep], axis=1), axis=0)
    e = np.sort(tri[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, per_edge = np.unique(e, axis=0, return_counts=True)
    return {"faces_in": len(F), "unreferenced": n - len(used),
            "duplicates": len(used) - len(np.unique(exact[used])),
            "close": len(np.unique(exact[used])) - len(np.unique(label[used])),
            "degenerate": int((~keep).sum()), "duplicate_faces": int(keep.sum()) - len(tri),
            "faces": len(tri), "non_manifold_edges": int((per_edge > 2).sum())}


def write(p: Path, text: str) -> Path:
    p.write_text(text)
    return p


TETRA = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


def assert_user_error(path, *fragments):
    with pytest.raises(UserError) as ei:
        load_mesh(path)
    msg = str(ei.value)
    assert "\n" not in msg
    assert Path(path).name in msg, msg
    for frag in fragments:
        assert frag in msg.lower(), msg
    with pytest.raises(UserError):  # clean_mesh reports the same
        clean_mesh(path)
    return msg


# --- rejected inputs -----------------------------------------------------------------------------

def test_missing_file_and_directory(tmp_path):
    assert_user_error(tmp_path / "nope.obj", "not found")
    d = tmp_path / "adir.obj"
    d.mkdir()
    assert_user_error(d, "directory")


def test_unsupported_extension(tmp_path):
    assert_user_error(write(tmp_path / "mesh.xyz", TETRA), "unsupported")
    assert_user_error(write(tmp_path / "noext", TETRA), "unsupported")


@pytest.mark.parametrize("ext", [".obj", ".ply", ".stl", ".off", ".glb"])
def test_empty_file(tmp_path, ext):
    p = tmp_path / f"empty{ext}"
    p.write_bytes(b"")
    assert_user_error(p, "empty")


@pytest.mark.parametrize("ext", [".obj", ".ply", ".stl", ".off", ".glb"])
def test_garbage_bytes(tmp_path, ext):
    p = tmp_path / f"garbage{ext}"
    p.write_bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8).tobytes())
    assert_user_error(p, "not a text obj file" if ext == ".obj" else "could not read")


def test_garbage_text_obj(tmp_path):
    assert_user_error(write(tmp_path / "words.obj", "hello world\nthis is not a mesh\n"), "not a readable obj")


def test_no_faces(tmp_path):
    assert_user_error(write(tmp_path / "points.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n"), "no faces")
    cloud = trimesh.PointCloud(np.random.default_rng(0).random((20, 3)))
    p = tmp_path / "cloud.ply"
    cloud.export(p)
    assert_user_error(p, "no faces")
    assert_user_error(write(tmp_path / "lines.obj", "v 0 0 0\nv 1 0 0\nl 1 2\n"), "no faces")


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_non_finite_coordinates(tmp_path, bad):
    assert_user_error(write(tmp_path / "nan.obj", TETRA.replace("v 0 1 0", f"v 0 {bad} 0")),
                      "non-finite")
    off = f"OFF\n4 1 0\n0 0 0\n1 0 0\n0 {bad} 0\n0 0 1\n3 0 1 2\n"
    assert_user_error(write(tmp_path / "nan.off", off), "non-finite")


@pytest.mark.parametrize("face,needle", [("f 1 2 5", "references a vertex outside 1..4"),
                                        ("f 1 2 0", "malformed face on line 9"),
                                        ("f 1 2 -5", "references a vertex outside 1..4"),
                                        ("f 1 2 99/1", "references a vertex outside 1..4")])
def test_out_of_range_obj_index_is_rejected(tmp_path, face, needle):
    assert_user_error(write(tmp_path / "oor.obj", TETRA + face + "\n"), needle)


def test_out_of_range_vt_index_is_rejected(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nf 1/1 2/2 3/3\n"
    assert_user_error(write(tmp_path / "oorvt.obj", text), "texture coordinate")


def test_out_of_range_ply_index_is_rejected(tmp_path):
    ply = ("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
           "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
           "0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
    assert_user_error(write(tmp_path / "oor.ply", ply), "outside")


def test_malformed_lines(tmp_path):
    assert_user_error(write(tmp_path / "badv.obj", TETRA + "v 1 2\n"), "line 9")
    assert_user_error(write(tmp_path / "badf.obj", TETRA + "f 1 x 3\n"), "malformed face")


def test_zero_extent_and_degenerate(tmp_path):
    same = "v 1 1 1\nv 1 1 1\nv 1 1 1\nf 1 2 3\n"
    assert_user_error(write(tmp_path / "point.obj", same), "zero extent")
    collinear = "v 0 0 0\nv 1 1 1\nv 2 2 2\nv 3 3 3\nf 1 2 3\nf 2 3 4\n"
    assert_user_error(write(tmp_path / "line.obj", collinear), "zero area")


# --- loading -------------------------------------------------------------------------------------

def test_quads_and_ngons_are_triangulated(tmp_path):
    box = trimesh.creation.box()
    lines = [f"v {x} {y} {z}" for x, y, z in box.vertices]
    # the 6 faces of the unit cube as quads, plus a pentagon fan check below
    quads = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    lines += ["f " + " ".join(str(i + 1) for i in q) for q in quads]
    m = load_mesh(write(tmp_path / "quads.obj", "\n".join(lines) + "\n"))
    assert len(m.faces) == 12
    info = m.metadata["wir3d_load"]
    assert info["stats"]["polygons"] == 6 and info["stats"]["faces"] == 12
    r = clean_mesh(tmp_path / "quads.obj")
    assert r.meta["counts_after"]["boundary_edges"] == 0
    assert r.meta["counts_after"]["non_manifold_edges"] == 0
    pent = "v 0 0 0\nv 2 0 0\nv 3 1 0\nv 1 2 0\nv -1 1 0\nf 1 2 3 4 5\n"
    assert len(load_mesh(write(tmp_path / "pent.obj", pent)).faces) == 3


def test_negative_indices_and_vertex_formats(tmp_path):
    text = "v 0 0 0 1\nv 1 0 0 0.5 0.5 0.5\nv 0 1 0\nf -3 -2 -1\n# comment\nvn 0 0 1\ns off\n"
    m = load_mesh(write(tmp_path / "neg.obj", text))
    np.testing.assert_array_equal(m.faces, [[0, 1, 2]])


def test_multi_group_obj_is_one_mesh():
    p = shared("chair")
    raw = raw_obj(p)
    assert len(raw["groups"]) >= 2                     # the file really has several groups
    m = load_mesh(p)
    assert isinstance(m, trimesh.Trimesh)
    assert len(m.vertices) == len(raw["V"]) and len(m.faces) == len(raw["F"])   # nothing merged or split
    np.testing.assert_array_equal(m.faces, raw["F"])


def test_glb_scene_is_concatenated(tmp_path):
    a = trimesh.creation.box()
    b = trimesh.creation.icosphere(subdivisions=1)
    b.apply_translation([3, 0, 0])
    scene = trimesh.Scene()
    scene.add_geometry(a, node_name="a")
    scene.add_geometry(b, node_name="b", transform=trimesh.transformations.translation_matrix([0, 2, 0]))
    p = tmp_path / "scene.glb"
    scene.export(p)
    m = load_mesh(p)
    assert len(m.faces) == len(a.faces) + len(b.faces)
    # the scene-graph transform was applied
    assert m.vertices[:, 1].max() == pytest.approx(3.0)
    r = clean_mesh(p)
    assert r.meta["counts_after"]["components"] == 2
    assert r.meta["format"] == "glb" and not r.meta["textured"]


def _textured_box(color, size=8):
    box = trimesh.creation.box()
    box = box.subdivide()  # 48 faces
    uv = (box.vertices[:, :2] + 0.5).clip(0, 1)
    img = Image.new("RGB", (size, size), color)
    box.visual = trimesh.visual.TextureVisuals(uv=uv, image=img)
    return box


def test_glb_texture_kept_and_dropped(tmp_path):
    p = tmp_path / "tex.glb"
    _textured_box((255, 0, 0), 16).export(p)
    r = clean_mesh(p)
    assert r.meta["textured"] and r.texture is not None and r.texture.size == (16, 16)
    assert r.uv is not None and r.uv.shape == (len(r.vertices), 2)
    assert r.meta["texture_size"] == [16, 16]

    scene = trimesh.Scene()
    scene.add_geometry(_textured_box((255, 0, 0)), node_name="red")
    scene.add_geometry(_textured_box((0, 0, 255)), node_name="blue",
                       transform=trimesh.transformations.translation_matrix([2, 0, 0]))
    p2 = tmp_path / "two.glb"
    scene.export(p2)
    r2 = clean_mesh(p2)   # two images: one atlas, each part's UVs in its tile (tests/mesh/test_appearance.py)
    assert r2.meta["textured"] and r2.meta["appearance"]["kind"] == "atlas" and r2.meta["warnings"] == []
    assert r2.uv is not None and r2.meta["appearance"]["tiles"] == 2
    assert r2.meta["counts_after"]["faces"] == 96


def test_stl_soup_is_welded(tmp_path):
    p = tmp_path / "ico.stl"
    trimesh.creation.icosphere(subdivisions=2).export(p)
    r = clean_mesh(p)
    b, a = r.meta["counts_before"], r.meta["counts_after"]
    assert b["vertices"] == 3 * 320 and b["boundary_edges"] == 3 * 320
    assert a["vertices"] == 162 and a["boundary_edges"] == 0 and a["components"] == 1
    assert any("duplicate vertices" in s for s in r.meta["repairs"])


# --- textures ------------------------------------------------------------------------------------

def test_textured_obj_keeps_uv_seams():
    p = shared("spot")
    raw = trimesh.load(p, process=False)  # independent reference: trimesh's own OBJ reader
    size = raw.visual.material.image.size
    r = clean_mesh(p, remove_interior=False)   # every UV of the file (the stand-in toy has buried part ends)
    assert r.textured and r.texture.size == size
    assert r.meta["textured"] and r.meta["texture_size"] == list(size)
    # every cleaned (position, uv) pair exists in the file
    ref = np.c_[raw.vertices, raw.visual.uv]
    got = np.c_[r.to_original(r.vertices), r.uv]
    assert cKDTree(ref).query(got)[0].max() < 1e-9
    n_uv = len(np.unique(np.round(raw.visual.uv, 6), axis=0))
    assert len(np.unique(np.round(r.uv, 6), axis=0)) >= n_uv - 5
    # the seams were not welded (more vertices than positions) but geometry is closed once welded
    welded = r.meta["counts_after_welded_by_position"]
    assert welded["boundary_edges"] == 0 and welded["non_manifold_edges"] == 0
    assert r.meta["counts_after"]["vertices"] > welded["vertices"]
    assert r.meta["counts_after"]["faces"] == len(raw.faces)


def test_missing_mtl_and_missing_texture(capsys, tmp_path):
    for name in ("vase", "beetle"):
        p = shared(name)
        (lib,) = raw_obj(p)["mtllibs"]                    # the one MTL the file names ...
        assert not (p.parent / lib).exists()              # ... is not there
        r = clean_mesh(p)
        assert not r.meta["textured"] and r.uv is None
        assert any(lib in w and "not found" in w for w in r.meta["warnings"]), r.meta["warnings"]

    text = "mtllib m.mtl\nusemtl skin\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvt 0 0\nvt 1 0\nvt 0 1\n"
    text += "f 1/1 3/3 2/2\nf 1/1 2/2 4/3\nf 1/1 4/3 3/2\nf 2/2 3/3 4/1\n"
    write(tmp_path / "t.obj", text)
    write(tmp_path / "m.mtl", "newmtl skin\nKd 1 1 1\nmap_Kd skin.png\n")
    from pipeline.errors import collect_warnings

    capsys.readouterr()
    with collect_warnings() as seen:
        r = clean_mesh(tmp_path / "t.obj")
    assert r.meta["appearance"]["kind"] == "material_colors"          # the material keeps its Kd (white)
    assert r.meta["appearance"]["materials"][0]["color"] == [1.0, 1.0, 1.0]
    assert any("skin.png" in w for w in r.meta["warnings"])
    assert any("skin.png" in w for w in seen.messages)          # recorded for metrics.json ...
    err = [line for line in capsys.readouterr().err.splitlines() if "skin.png" in line]
    assert len(err) == 1 and err[0].startswith("wir3d: warning: ")  # ... and printed as one line
    Image.new("RGB", (4, 2), (10, 20, 30)).save(tmp_path / "skin.png")
    r = clean_mesh(tmp_path / "t.obj")
    assert r.meta["textured"] and r.texture.size == (4, 2) and r.meta["warnings"] == []


# --- repairs -------------------------------------------------------------------------------------

def _dirty_obj(tmp_path) -> Path:
    s = trimesh.creation.icosphere(subdivisions=2)  # 162 v, 320 f, closed
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    V = np.vstack([V, [[5, 5, 5], [6, 6, 6], [7, 7, 7]]])                     # 3 unreferenced
    V = np.vstack([V, V[F[0]]])                                               # duplicated positions
    n = len(V)
    F = np.vstack([F, [[n - 3, n - 2, n - 1]],                                 # face on the duplicates
                   F[5:7],                                                    # 2 exact duplicates
                   F[8:9, ::-1]])                                             # opposite winding copy
    V = np.vstack([V, [[0, 0, 2]]])                                           # a fin on edge F[10]
    F = np.vstack([F, [[F[10, 0], F[10, 1], len(V) - 1]]])
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in V] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in F]
    return write(tmp_path / "dirty.obj", "\n".join(lines) + "\n")


def test_repairs_are_counted(tmp_path):
    logs: list[str] = []
    r = clean_mesh(_dirty_obj(tmp_path), log=logs.append)
    reps = r.meta["repairs"]
    text = " | ".join(reps)
    assert "removed 3 unreferenced vertices" in text
    assert "merged 3 duplicate vertices" in text
    assert any(s.startswith("removed 4 duplicate faces") for s in reps), text  # 2 + 1 + the copy of F[0]
    assert any("non-manifold edges" in s for s in reps), text
    assert all(s in logs for s in reps)
    b, a = r.meta["counts_before"], r.meta["counts_after"]
    assert b["unreferenced_vertices"] == 3 and b["non_manifold_edges"] >= 1
    assert a["non_manifold_edges"] == 0 and a["unreferenced_vertices"] == 0
    assert a["faces"] == 321  # the sphere + the fin: nothing of the surface lost
    assert r.faces.dtype == np.int64 and r.vertices.dtype == np.float64


def test_double_sided_faces_leave_one_outward_winding(tmp_path):
    """Every face stored twice, once per winding (as in the shared chair): after the duplicates go, the kept
    copies disagree about the winding; the repair flips them to one winding, outward on a closed part, so
    face normals (shading, Freestyle creases) no longer alternate."""
    s = trimesh.creation.icosphere(subdivisions=2)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    rng = np.random.default_rng(0)
    flip = rng.random(len(F)) < 0.5
    first = np.where(flip[:, None], F[:, ::-1], F)                  # which copy comes first is random
    both = np.vstack([np.stack([first, first[:, ::-1]], 1).reshape(-1, 3)])
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in V] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in both]
    r = clean_mesh(write(tmp_path / "two_sided.obj", "\n".join(lines) + "\n"))
    out = trimesh.Trimesh(r.vertices, r.faces, process=False)
    assert len(r.faces) == len(F)
    assert out.is_winding_consistent and out.volume > 0              # coherent and outward
    assert any(s.startswith("flipped") for s in r.meta["repairs"]), r.meta["repairs"]


def test_merge_tolerance(tmp_path):
    text = TETRA + "v 1.0000000001 0 0\nf 5 3 4\n"  # a near-duplicate of vertex 2
    r = clean_mesh(write(tmp_path / "near.obj", text))
    assert any("closer than" in s for s in r.meta["repairs"])
    assert r.meta["counts_after"]["vertices"] == 4
    r0 = clean_mesh(tmp_path / "near.obj", merge_tolerance=0.0)
    assert not any("closer than" in s for s in r0.meta["repairs"])
    assert r0.meta["counts_after"]["vertices"] > 4


def test_topology_stats_simple():
    st = topology_stats(4, np.array([[0, 1, 2]]))
    assert st == {"vertices": 4, "faces": 1, "boundary_edges": 3, "non_manifold_edges": 0,
                  "components": 1, "unreferenced_vertices": 1}


# --- normalisation, decimation, outputs ----------------------------------------------------------

def test_normalisation_roundtrip():
    p = shared("suzanne")
    raw = load_mesh(p)
    r = clean_mesh(p)
    assert np.linalg.norm(r.vertices, axis=1).max() == pytest.approx(1.0)
    np.testing.assert_allclose(0.5 * (r.vertices.min(0) + r.vertices.max(0)), 0.0, atol=1e-12)
    back = r.to_original(r.vertices)
    np.testing.assert_allclose(back.min(0), np.asarray(raw.vertices).min(0), atol=1e-9)
    np.testing.assert_allclose(back.max(0), np.asarray(raw.vertices).max(0), atol=1e-9)
    assert r.meta["normalization"]["scale"] == pytest.approx(r.scale)


def _parts(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Connected part of each face, through shared positions (UV seams do not split a part)."""
    _, inv = np.unique(V, axis=0, return_inverse=True)
    W = inv.reshape(-1)[F]
    n = int(W.max()) + 1
    g = coo_matrix((np.ones(2 * len(W)), (np.r_[W[:, 0], W[:, 1]], np.r_[W[:, 1], W[:, 2]])), shape=(n, n))
    return connected_components(g, directed=False)[1][W[:, 0]]


def test_decimation_and_written_files(tmp_path):
    raw = trimesh.load(shared("spot"), process=False)
    n_faces, size = len(raw.faces), raw.visual.material.image.size
    target = n_faces // 4                                # spot: 5856 -> 1464
    r = clean_mesh(shared("spot"), decimate_above=2 * target, decimate_target=target, remove_interior=False)
    assert r.meta["render_mesh"]["decimated"]
    nf = r.meta["render_mesh"]["faces"]
    assert 0.93 * target <= nf <= target and len(r.render_faces) == nf
    assert r.render_uv is not None and r.render_uv.shape == (len(r.render_vertices), 2)
    assert len(r.faces) == n_faces  # the reference stays full resolution
    # UVs of the decimated copy agree with the full mesh (compare at face centroids, off seams), each
    # decimated part against the full part it came from (parts that interpenetrate, like the legs of the
    # procedural stand-in, would otherwise lend their UVs near the intersection)
    from pipeline.geometry.distance import raycasting_scene as _raycasting_scene
    import open3d as o3d

    def closest(faces, points):
        ans = _raycasting_scene(r.vertices, faces).compute_closest_points(o3d.core.Tensor(points.astype(np.float32)))
        return ans["primitive_ids"].numpy(), ans["primitive_uvs"].numpy()

    c3 = r.render_vertices[r.render_faces].mean(1)
    cuv = r.render_uv[r.render_faces].mean(1)
    full_part, dec_part = _parts(r.vertices, r.faces), _parts(r.render_vertices, r.render_faces)
    landed = full_part[closest(r.faces, c3)[0]]
    source = {k: np.bincount(landed[dec_part == k]).argmax() for k in np.unique(dec_part)}
    err = np.full(len(c3), np.inf)
    for k, src in source.items():
        sel, faces = dec_part == k, r.faces[full_part == src]
        ids, bc = closest(faces, c3[sel])
        w = np.c_[1 - bc.sum(1), bc]
        err[sel] = np.linalg.norm((r.uv[faces[ids]] * w[:, :, None]).sum(1) - cuv[sel], axis=1)
    assert np.quantile(err, 0.99) < 0.02
    out = write_clean_mesh(r, tmp_path / "out")
    for key in ("mesh_npz", "mesh_obj", "mesh_mtl", "texture", "render_mesh_npz", "meta"):
        assert out[key].is_file(), key
    z = np.load(out["mesh_npz"])
    np.testing.assert_array_equal(z["vertices"], r.vertices)
    np.testing.assert_array_equal(z["faces"], r.faces)
    np.testing.assert_array_equal(z["uv"], r.uv)
    rz = np.load(out["render_mesh_npz"])
    assert len(rz["faces"]) == nf and "uv" in rz
    meta = json.loads(out["meta"].read_text())
    for key in ("counts_before", "counts_after", "repairs", "normalization", "textured", "texture_size",
                "source", "render_mesh", "warnings", "seconds"):
        assert key in meta, key
    assert meta["render_mesh"]["faces"] == nf
    back = trimesh.load(out["mesh_obj"], process=False)
    assert len(back.faces) == n_faces
    assert isinstance(back.visual, trimesh.visual.TextureVisuals)
    assert back.visual.material.image.size == size
    np.testing.assert_allclose(back.vertices, r.vertices, atol=1e-7)
    np.testing.assert_allclose(back.visual.uv, r.uv, atol=1e-7)


def test_untextured_outputs_without_decimation(tmp_path):
    r = clean_mesh(shared("cow"))
    out = write_clean_mesh(r, tmp_path)
    assert "texture" not in out and not (tmp_path / "texture.png").exists()
    a, b = np.load(out["mesh_npz"]), np.load(out["render_mesh_npz"])
    np.testing.assert_array_equal(a["faces"], b["faces"])
    assert "uv" not in a
    back = trimesh.load(out["mesh_obj"], process=False)
    assert len(back.faces) == len(r.faces)


def test_untextured_decimation_geometry():
    assert len(raw_obj(shared("armadillo"))["F"]) > 20000
    r = clean_mesh(shared("armadillo"), decimate_above=20000, decimate_target=8000)
    assert 7800 <= len(r.render_faces) <= 8000 and r.render_uv is None
    assert np.abs(r.render_vertices).max() <= 1.01


# --- the shared benchmark set (or its procedural stand-ins) -------------------------------------------

#: what each mesh is known for (README of the shared set); the counts are derived from the file
#: the shared meshes with faces no outside viewpoint sees (parts buried in parts, suzanne's eye backs)
HAS_INTERIOR = ("chair", "suzanne", "cesium_milk_truck", "shapenet_car", "two_cylinder_engine")
#: the shared meshes with loose pieces under mesh.floater_size (1 % of the bounding-box diagonal): the car's rivets
HAS_FLOATERS = ("shapenet_car",)
#: the shared meshes whose non-manifold edges the vertex split does not all repair
NON_MANIFOLD_LEFT = ("shapenet_car",)
MUST_REPAIR = {"chair": ("duplicate_faces", "non_manifold_edges"), "bunny": ("unreferenced",),
               "teapot": ("duplicates",), "camel": ("duplicates",), "beetle": ("non_manifold_edges",)}


def stand_in(path: Path) -> bool:
    return not path.resolve().is_relative_to(SHARED_MESHES)


@pytest.mark.slow
@pytest.mark.parametrize("name", ALL_SHARED)
def test_every_shared_mesh_cleans(name):
    path = shared(name)
    exp = expected_cleanup(path)
    r = clean_mesh(path, decimate_above=10 ** 9)  # decimation is tested separately
    assert isinstance(r, CleanResult)
    a = r.meta["counts_after"]
    assert a["faces"] > 0 and a["unreferenced_vertices"] == 0
    # the split leaves some on the car (faces sharing an edge it adds no vertex to); removing their faces instead
    # opened slits in its body the renders show (its interior then seen through them): they are kept
    assert a["non_manifold_edges"] == 0 or name in NON_MANIFOLD_LEFT, a
    assert np.isfinite(r.vertices).all()
    assert np.linalg.norm(r.vertices, axis=1).max() == pytest.approx(1.0)
    textured = name in TEXTURED
    assert r.meta["textured"] == textured
    assert r.meta["counts_before"]["faces"] == exp["faces_in"]
    removed = (r.meta["interior"] or {}).get("faces_removed", 0)
    floaters = r.meta["floaters"].get("faces", 0)
    reps = " | ".join(r.meta["repairs"])
    # every face kept but degenerate, duplicate, hidden ones and floaters (on the car pymeshlab's duplicate removal
    # after its edge splits differs from the count of the welded file by 18 of 28,787 faces)
    assert abs(a["faces"] + removed + floaters - exp["faces"]) <= (0 if name not in NON_MANIFOLD_LEFT else 20), exp
    assert (floaters > 0) == (name in HAS_FLOATERS and not stand_in(path)), r.meta["floaters"]
    # the procedural toys have buried part ends
    assert removed == 0 or name in HAS_INTERIOR or stand_in(path), (name, r.meta["interior"])
    for key in MUST_REPAIR.get(name, ()):
        assert exp[key] > 0, (name, key, exp)          # the file has what the mesh is known for
    said = {"unreferenced": f"removed {exp['unreferenced']} unreferenced vertices",
            "duplicate_faces": f"removed {exp['duplicate_faces']} duplicate faces",
            "non_manifold_edges": f"repaired {exp['non_manifold_edges']} non-manifold edges"}
    if not textured:  # textured meshes weld on (position, UV), not on position alone
        said["duplicates"] = f"merged {exp['duplicates']} duplicate vertices"
        said["close"] = f"merged {exp['close']} vertices closer than"
    if name in NON_MANIFOLD_LEFT:  # pymeshlab's counts on the car's 813 non-manifold edges are its own: said, not equal
        said = {"unreferenced": "unreferenced vertices", "duplicate_faces": "duplicate faces",
                "non_manifold_edges": "non-manifold edges", "duplicates": "duplicate vertices",
                "close": "vertices closer than"}
    for key, text in said.items():
        assert (text in reps) == (exp[key] > 0), (key, text, reps)


def test_pymeshlab_is_not_imported_with_the_module():
    import subprocess
    import sys

    code = "import sys, pipeline.mesh; sys.exit('pymeshlab' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).resolve().parent.parent).returncode == 0


def test_multiple_mtllibs_on_one_line(tmp_path):
    text = "mtllib a.mtl b.mtl\nusemtl skin\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n"
    text += "f 1/1 2/2 3/3\n"
    write(tmp_path / "t.obj", text)
    write(tmp_path / "b.mtl", "newmtl skin\nmap_Kd skin.png\n")
    Image.new("RGB", (2, 4)).save(tmp_path / "skin.png")
    r = clean_mesh(tmp_path / "t.obj")
    assert r.meta["textured"] and r.texture.size == (2, 4)
    assert any("a.mtl" in w for w in r.meta["warnings"])
