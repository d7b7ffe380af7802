"""Repair with pymeshlab and decimation of the render copy.

Repair: remove unreferenced vertices -> weld duplicate vertices -> merge vertices closer than
``merge_tolerance`` x bbox diagonal -> remove zero-area faces -> remove duplicate faces (also the
opposite-winding copies of double-sided meshes) -> repair non-manifold edges and vertices (split),
repeated until clean -> remove unreferenced vertices -> one coherent winding per connected part.

Textured and coloured meshes carry per-vertex UVs / colours (vertices split at UV or colour seams). Welding
by position would merge the two sides of a seam and lose them, so for them welding is done in numpy on
(position, UV, colour) and the tolerance merge is skipped. The original vertex index rides through pymeshlab in the per-vertex quality,
so UVs are looked up exactly afterwards, also for vertices that pymeshlab created by splitting.

Decimation: quadric edge collapse to ``target`` faces, texture-aware on wedge UVs for textured meshes.
Work copy of a scan-sized mesh (:func:`work_copy`): open3d vertex clustering to about 2x the target first (linear
time; the quadric collapse of 1.9 M faces alone took ~70 s), then the same quadric collapse.
pymeshlab is imported lazily inside functions: importing it before ``bpy`` breaks ``bpy``.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..errors import warn
from .topology import topology_stats

__all__ = ["repair", "decimate", "work_copy", "CLUSTER_FACTOR"]

#: the vertex clustering of :func:`work_copy` aims at this many times the target faces
CLUSTER_FACTOR = 2.0


#: pymeshlab's "Split Vertices" detaches the faces around a non-manifold edge and keeps every
#: face (the surface, hence distances and renders, stays the same); "Remove Faces" punches holes
#: (chair: 54 faces, beetle: 45 faces lost).
_NON_MANIFOLD_EDGE_METHOD = "Split Vertices"


def repair(V: np.ndarray, F: np.ndarray, uv: np.ndarray | None, merge_tolerance: float,
            say: Callable[[str], None], colors: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, list[str]]:
    """Repair (V, 3) / (F, 3) with per-vertex ``uv`` (V, 2) and ``colors`` (V, 3) carried along (either may be
    None); returns (V2, F2, uv2, colors2, repairs)."""
    import pymeshlab as ml

    repairs: list[str] = []

    def record(msg: str) -> None:
        repairs.append(msg)
        say(msg)

    src0 = np.arange(len(V))
    split = uv is not None or colors is not None
    if split:
        # weld only vertices equal in position AND uv / colour; seams stay split
        what = " and ".join(n for n, a in (("UV", uv), ("colour", colors)) if a is not None)
        key = np.concatenate([V] + [a for a in (uv, colors) if a is not None], axis=1)
        _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
        inv = inv.reshape(-1)
        n_merged = len(V) - len(first)
        if n_merged:
            record(f"merged {n_merged} duplicate vertices (same position and {what})")
        used = np.zeros(len(first), bool)
        used[inv[F]] = True
        n_seam = int(used.sum() - len(np.unique(V[first][used], axis=0)))
        if n_seam:
            record(f"{'textured' if uv is not None else 'coloured'}: skipped welding by position and the "
                   f"tolerance merge, keeping {n_seam} {what}-seam vertices split")
        V, F, src0 = V[first], inv[F], first

    ms = ml.MeshSet()
    ms.add_mesh(ml.Mesh(vertex_matrix=np.ascontiguousarray(V, dtype=np.float64),
                        face_matrix=np.ascontiguousarray(F, dtype=np.int32),
                        v_scalar_array=np.arange(len(V), dtype=np.float64)))

    def counts() -> tuple[int, int]:
        m = ms.current_mesh()
        return m.vertex_number(), m.face_number()

    def run(filter_name: str, **kw) -> tuple[int, int]:
        v0, f0 = counts()
        getattr(ms, filter_name)(**kw)
        v1, f1 = counts()
        return v0 - v1, f0 - f1

    dv, _ = run("meshing_remove_unreferenced_vertices")
    if dv:
        record(f"removed {dv} unreferenced vertices")
    if not split:
        dv, df = run("meshing_remove_duplicate_vertices")
        if dv:
            record(f"merged {dv} duplicate vertices (same position)"
                   + (f", dropping {df} faces that became degenerate" if df else ""))
        if merge_tolerance > 0:
            # PercentageValue silently does nothing for tiny percentages: pass an absolute value
            diag = float(ms.current_mesh().bounding_box().diagonal())
            dv, df = run("meshing_merge_close_vertices",
                         threshold=ml.PureValue(merge_tolerance * diag))
            if dv:
                record(f"merged {dv} vertices closer than {merge_tolerance:g} of the bbox diagonal"
                       + (f", dropping {df} degenerate faces" if df else ""))
    _, df = run("meshing_remove_null_faces")
    if df:
        record(f"removed {df} zero-area faces")
    _, df = run("meshing_remove_duplicate_faces")
    if df:
        record(f"removed {df} duplicate faces (incl. opposite-winding copies)")
    for _ in range(3):
        m = ms.current_mesh()
        nme = topology_stats(m.vertex_number(), m.face_matrix())["non_manifold_edges"]
        if nme:
            v0, f0 = counts()
            ms.meshing_repair_non_manifold_edges(method=_NON_MANIFOLD_EDGE_METHOD)
            ms.meshing_remove_unreferenced_vertices()  # the split leaves the old copies behind
            v1, f1 = counts()
            record(f"repaired {nme} non-manifold edges by splitting vertices ({v1 - v0} vertices added"
                   + (f", {f0 - f1} faces removed" if f0 != f1 else "") + ")")
        dv, _ = run("meshing_repair_non_manifold_vertices", vertdispratio=0.0)
        if dv < 0:
            record(f"split non-manifold (pinched) vertices ({-dv} vertices added)")
        dv, _ = run("meshing_remove_unreferenced_vertices")
        if dv:
            record(f"removed {dv} vertices left unreferenced")
        if nme == 0:
            break
    m = ms.current_mesh()
    V2 = np.array(m.vertex_matrix(), dtype=np.float64)
    F2 = np.array(m.face_matrix(), dtype=np.int64)
    F2, n_flipped = orient_coherently(V2, F2)
    if n_flipped:
        record(f"flipped {n_flipped} faces to one winding per connected part (outward where closed)")
    src = np.rint(m.vertex_scalar_array()).astype(np.int64)
    uv2 = uv[src0[src]] if uv is not None else None
    colors2 = colors[src0[src]] if colors is not None else None
    return V2, F2, uv2, colors2, repairs


def orient_coherently(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, int]:
    """Faces (M, 3) with one winding per connected part, outward for closed parts (trimesh's fix_normals),
    and how many faces were flipped. A double-sided mesh whose opposite-winding copies were removed keeps
    one copy of each face with whichever winding it had: neighbours then disagree, which shades the surface
    in stripes and makes Freestyle see a crease at every edge between them."""
    import trimesh

    mesh = trimesh.Trimesh(V, F, process=False)
    if len(F) == 0 or mesh.is_winding_consistent:
        return F, 0
    trimesh.repair.fix_normals(mesh, multibody=True)
    out = np.asarray(mesh.faces, dtype=np.int64)
    return out, int((out != F).any(axis=1).sum())


def decimate(V: np.ndarray, F: np.ndarray, uv: np.ndarray | None, target: int,
              say: Callable[[str], None], colors: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, str | None]:
    """Quadric edge collapse to ``target`` faces; returns (V, F, uv, colors, warning). Per-vertex ``colors``
    (V, 3) ride as pymeshlab vertex colours (a collapse keeps one end's colour)."""
    import pymeshlab as ml

    vc = {} if colors is None else {"v_color_matrix": np.ascontiguousarray(
        np.c_[np.asarray(colors, np.float64)[:, :3], np.ones(len(V))])}

    def colors_of(m, idx=None):
        if colors is None:
            return None
        c = np.array(m.vertex_color_matrix(), dtype=np.float64)[:, :3]
        return c if idx is None else c[idx]

    common = dict(targetfacenum=int(target), qualitythr=0.3, preserveboundary=True, boundaryweight=1.0,
                  preservenormal=True, optimalplacement=True, planarquadric=True)
    warning = None
    if uv is not None:
        try:
            ms = ml.MeshSet()
            ms.add_mesh(ml.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32),
                                v_tex_coords_matrix=np.ascontiguousarray(uv, dtype=np.float64), **vc))
            ms.compute_texcoord_transfer_vertex_to_wedge()
            ms.meshing_decimation_quadric_edge_collapse_with_texture(extratcoordw=1.0, **common)
            ms.meshing_remove_unreferenced_vertices()
            m = ms.current_mesh()
            Vd = np.array(m.vertex_matrix(), dtype=np.float64)
            Fd = np.array(m.face_matrix(), dtype=np.int64)
            W = np.array(m.wedge_tex_coord_matrix(), dtype=np.float64).reshape(-1, 3, 2)
            rows = np.concatenate([Fd.reshape(-1, 1).astype(np.float64), W.reshape(-1, 2)], axis=1)
            urows, inv = np.unique(rows, axis=0, return_inverse=True)
            idx = urows[:, 0].astype(np.int64)
            return Vd[idx], inv.reshape(-1, 3).astype(np.int64), urows[:, 1:], colors_of(m, idx), None
        except Exception as exc:  # fall back to geometry only
            warning = f"texture-aware decimation failed ({exc}); render mesh decimated untextured"
            warn(warning)
    ms = ml.MeshSet()
    ms.add_mesh(ml.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32), **vc))
    ms.meshing_decimation_quadric_edge_collapse(preservetopology=False, autoclean=True, **common)
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    return (np.array(m.vertex_matrix(), dtype=np.float64), np.array(m.face_matrix(), dtype=np.int64),
            None, colors_of(m), warning)




def work_copy(V: np.ndarray, F: np.ndarray, uv: np.ndarray | None, target: int, say: Callable[[str], None],
              colors: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, str | None]:
    """A decimated copy of (V, 3) / (F, 3) with about ``target`` faces; returns (V, F, uv, colors, warning).

    Untextured, uncoloured meshes above ``CLUSTER_FACTOR`` x ``target`` faces are first vertex-clustered
    (open3d; cell = sqrt(2 area / (CLUSTER_FACTOR target)), a vertex per occupied cell, null and duplicate
    faces removed), then :func:`decimate` collapses to ``target``. Textured or coloured meshes go straight to
    :func:`decimate` (the texture-aware collapse keeps their UVs and colours)."""
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    if uv is None and colors is None and len(F) > CLUSTER_FACTOR * target:
        import open3d as o3d

        tri = V[F]
        area = 0.5 * float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
        del tri
        cell = float(np.sqrt(2.0 * area / (CLUSTER_FACTOR * target)))
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(V), o3d.utility.Vector3iVector(F.astype(np.int32)))
        m = m.simplify_vertex_clustering(voxel_size=cell)
        m.remove_degenerate_triangles()
        m.remove_duplicated_triangles()
        m.remove_unreferenced_vertices()
        Vc, Fc = np.asarray(m.vertices, np.float64), np.asarray(m.triangles, np.int64)
        say(f"work copy: vertex clustering (cell {cell:.4g}) {len(F)} -> {len(Fc)} faces")
        V, F = Vc, Fc
    return decimate(V, F, uv, target, say, colors=colors)
