"""Floaters, holes and edges carried onto a decimated copy (pipeline/mesh/pieces.py), and what CleanMesh makes of them."""

from __future__ import annotations

import json

import numpy as np
import trimesh

from pipeline.errors import collect_warnings
from pipeline.mesh.clean import clean_mesh, write_clean_mesh
from pipeline.mesh.fixtures import scan_like, shell_with_parts
from pipeline.mesh.pieces import boundary_edges, drop_faces, find_floaters, hole_report, transfer_edges
from pipeline.mesh.procedural import write_obj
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
    assert r.meta["floaters"]["removed"] == 0 and r.meta["counts_after"]["components"] == made["parts"] + 1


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


def test_opened_edges_reach_a_decimated_render_copy(tmp_path):
    """A fine chair (legs pushed into the seat) decimated for rendering: the rims the interior removal opens, where
    the legs met the seat, are marked on the copy's vertices too, and only there (y = 0.45, on a leg's outline)."""
    V, F, _ = chair()
    m = trimesh.Trimesh(V, F, process=False)
    for _ in range(3):
        m = m.subdivide()
    path = write_obj(tmp_path / "chair.obj", m.vertices, [(None, m.faces, None)])
    r = clean_mesh(path, decimate_above=2000, decimate_target=1500)
    assert r.meta["render_mesh"]["decimated"] and r.cut_edges is not None
    cut = r.render_cut_edges
    assert cut is not None and len(cut) > 8
    rv = r.render_vertices
    assert len(rv) != len(r.vertices)
    a, b = r.vertices[r.cut_edges[:, 0]], r.vertices[r.cut_edges[:, 1]]

    def off(p):                                             # distance of points (P, 3) to the nearest opened edge
        t = np.clip(((p[:, None] - a[None]) * (b - a)[None]).sum(-1) / ((b - a) ** 2).sum(-1)[None], 0, 1)
        return np.linalg.norm(p[:, None] - (a[None] + t[..., None] * (b - a)[None]), axis=-1).min(1)

    ends = rv[cut]                                          # (K, 2, 3)
    assert off(ends.reshape(-1, 3)).max() < 1e-6 and off(ends.mean(1)).max() < 1e-6
    lengths = lambda e: np.linalg.norm(e[:, 0] - e[:, 1], axis=1).sum()  # noqa: E731
    assert lengths(ends) == np.float64(lengths(np.stack([a, b], 1))) or \
        abs(lengths(ends) / lengths(np.stack([a, b], 1)) - 1) < 0.02   # all of them
    # every decimated boundary edge off the rims is left alone
    none = transfer_edges(r.vertices, r.cut_edges, rv + 0.5, r.render_faces)
    assert none is None
    out = tmp_path / "clean"
    write_clean_mesh(r, out)
    with np.load(out / "render_mesh.npz") as d:
        np.testing.assert_array_equal(d["cut_edges"], cut)
