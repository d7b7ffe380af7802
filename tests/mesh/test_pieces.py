"""Floaters, holes and edges carried onto a decimated copy (pipeline/mesh/pieces.py), and what CleanMesh makes of them."""

from __future__ import annotations

import json

import numpy as np
import trimesh

from pipeline.errors import collect_warnings
from pipeline.mesh.clean import clean_mesh, write_clean_mesh
from pipeline.mesh.fixtures import scan_like, shell_with_parts
from pipeline.mesh.pieces import boundary_edges, drop_faces, find_floaters, hole_report
from procedural_parts import box, chair, join


def test_a_scans_floaters_are_removed_counted_and_warned(tmp_path):
    path, made = scan_like(tmp_path, n_floaters=30)
    with collect_warnings() as said:
        r = clean_mesh(path)
    fl = r.meta["floaters"]
    assert fl["removed"] == made["floaters"] and fl["faces"] == made["floater_faces"]
    assert 0 < fl["largest_size"] < 0.01 and fl["area_fraction"] < 0.001
    assert sum("removed 30 floaters" in w for w in said.messages) == 1
    assert any("removed 30 floaters" in w for w in r.meta["warnings"])
    # what is left is one piece per part of the toy: no fragment survives, the texture and UVs follow
    big = trimesh.Trimesh(r.vertices, r.faces)                # welded by position (UV seams split the vertices)
    sizes = [np.linalg.norm(np.ptp(c.vertices, axis=0)) for c in big.split(only_watertight=False)]
    assert min(sizes) > 0.05 * np.linalg.norm(np.ptp(r.vertices, axis=0))
    assert r.textured and len(r.uv) == len(r.vertices)
    # the hole cut into the back is reported (the borders the interior removal opens are not holes)
    assert r.meta["holes"]["holes"] == 1 and r.meta["holes"]["boundary_edges"] >= 3
    out = tmp_path / "clean"
    write_clean_mesh(r, out)
    meta = json.loads((out / "mesh_meta.json").read_text())
    assert meta["floaters"]["removed"] == 30 and meta["holes"]["holes"] == 1


def test_floaters_off_and_parts_of_an_assembly_are_kept(tmp_path):
    path, _ = scan_like(tmp_path, n_floaters=5)
    assert clean_mesh(path, floater_size=0.0, remove_interior=False).meta["floaters"]["removed"] == 0
    V, F, _ = chair()                                       # a seat and four legs: no part is that small
    assert find_floaters(V, F, 0.01)[1]["removed"] == 0
    path, made = shell_with_parts(tmp_path)
    r = clean_mesh(path)
    assert r.meta["floaters"]["removed"] == 0 and r.meta["counts_after"]["components"] > made["parts"]   # every fin


def test_floaters_are_pieces_by_position_and_a_soup_keeps_everything():
    V, F = box([0, 0, 0], [1, 1, 1])
    # a tiny box 1 % of the big one's size away, its vertices split in two halves (as UV seams split them)
    tv, tf = box([1.2, 0, 0], [1.203, 0.003, 0.003])
    Vs, Fs, part = join((V, F), (tv, tf))
    mask, rec = find_floaters(Vs, Fs, 0.01)
    np.testing.assert_array_equal(mask, part == 1)
    assert rec["removed"] == 1 and rec["pieces"] == 2
    dup = np.concatenate([Vs, Vs[len(V):]])                 # the small box's faces 6-11 use copies of its vertices
    Fd = Fs.copy()
    Fd[len(F) + 6:] += len(tv)
    assert find_floaters(dup, Fd, 0.01)[1]["removed"] == 1    # one piece, welded by position
    soup = join(*[box([i, 0, 0], [i + 0.001, 0.001, 0.001]) for i in range(5)])
    mask, rec = find_floaters(soup[0], soup[1], 0.01)
    assert not mask.any() and rec["removed"] == 0 and rec["kept"]["removed"] == 5


def test_drop_faces_keeps_per_vertex_arrays_aligned():
    V, F = box([0, 0, 0], [1, 1, 1])
    uv = V[:, :2] * 0.5
    drop = np.zeros(len(F), dtype=bool)
    drop[:4] = True
    V2, F2, uv2, none, remap = drop_faces(V, F, drop, uv, None)
    assert none is None and len(F2) == len(F) - 4
    np.testing.assert_array_equal(V2[F2], V[F[~drop]])       # the same triangles, re-indexed
    np.testing.assert_array_equal(uv2[F2], uv[F[~drop]])
    assert (remap == -1).sum() == len(V) - len(V2)


def test_hole_report_counts_loops_against_an_independent_count():
    s = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(s.vertices), np.asarray(s.faces)
    c = V[F].mean(1)
    cut = (c[:, 0] > 0.8) | (c[:, 1] > 0.9)                   # two caps off: two holes
    rep = hole_report(V, F[~cut])
    ref = trimesh.Trimesh(V, F[~cut], process=False)
    loops = trimesh.graph.connected_components(ref.edges_sorted[trimesh.grouping.group_rows(ref.edges_sorted,
                                                                                            require_count=1)])
    assert rep["holes"] == len(loops) == 2
    assert rep["boundary_edges"] == len(boundary_edges(F[~cut], len(V)))
    assert hole_report(V, F)["holes"] == 0
