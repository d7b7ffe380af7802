"""Loose pieces and holes of a cleaned mesh: the floaters CleanMesh removes and the holes it reports.

Floaters (:func:`find_floaters`)
    A photogrammetry mesh comes with small loose fragments around its surface (foam_disc_scan: 49 pieces of 4 to
    12 faces, each under 0.4 % of the bounding-box diagonal, 0.05-1 % from the main surface). A connected piece
    (vertices welded by position, so UV and colour seams do not split it) whose own bounding-box diagonal is below
    ``max_size`` x the mesh's is a floater: at 1 % it spans about two pixels of a 224-pixel training view and a
    Freestyle drawing makes it a dot of ink, no line of the shape. The smallest parts of the shared CAD meshes
    (the engine's 4.4 % bolts, the car's 0.2-0.5 % rivets and pedals, most of them inside the body) and every piece
    of the quality meshes are kept or would be invisible anyway; a mesh whose pieces are all that small (a soup)
    keeps everything.

Holes (:func:`hole_report`)
    The boundary loops of the mesh (edges of one face, chained), with their length relative to the bounding-box
    diagonal: reported, not filled (Freestyle draws a hole's rim as a border line, which a scan's open edge is).

Not carried onto a decimated render copy: the edges the interior removal opened (``cut_edges``), erased from the
    hidden-line drawings where the render copy is the mesh itself. Carried onto the engine's decimated copy by
    position (4,810 edges) they cost a Freestyle pass per render set, and where they are that many the erasure
    punches holes into every line they cross (the ShapeNet car's, whose copy is not decimated: hidden-only ink on
    0.46 of its surface pixels as Freestyle draws it, 0.12 once erased).
"""

from __future__ import annotations

import numpy as np

__all__ = ["find_floaters", "drop_faces", "hole_report", "boundary_edges"]


def _components(V: np.ndarray, F: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """(count, face labels (F,), position-welded faces (F, 3)) of the connected pieces, vertices welded by position."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from .topology import welded_faces

    n, Fw = welded_faces(V, F)
    g = coo_matrix((np.ones(2 * len(Fw)), (np.repeat(Fw[:, 0], 2), Fw[:, 1:].ravel())), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    used, flab = np.unique(lab[Fw[:, 0]], return_inverse=True)
    return len(used), flab.reshape(-1), Fw


def find_floaters(V: np.ndarray, F: np.ndarray, max_size: float) -> tuple[np.ndarray, dict]:
    """(F,) bool mask of the faces of floaters (see the module docstring) and a record of them; ``max_size`` <= 0
    finds none."""
    F = np.asarray(F, dtype=np.int64)
    none = np.zeros(len(F), dtype=bool)
    if max_size <= 0 or len(F) == 0:
        return none, {"removed": 0}
    n, lab, _ = _components(V, F)
    if n < 2:
        return none, {"removed": 0}
    diag = float(np.linalg.norm(V.max(0) - V.min(0))) or 1.0
    P = V[F].reshape(-1, 3)
    key = np.repeat(lab, 3)
    lo = np.full((n, 3), np.inf)
    hi = np.full((n, 3), -np.inf)
    np.minimum.at(lo, key, P)
    np.maximum.at(hi, key, P)
    size = np.linalg.norm(hi - lo, axis=1) / diag
    small = size < max_size
    mask = small[lab]
    tri = V[F]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    rec = {"removed": int(small.sum()), "faces": int(mask.sum()),
           "area_fraction": round(float(area[mask].sum() / max(area.sum(), 1e-300)), 6),
           "largest_size": round(float(size[small].max()), 6) if small.any() else 0.0,
           "pieces": int(n), "max_size": max_size}
    if small.all():  # every piece that small: a soup of fragments, not floaters around a surface
        return none, {"removed": 0, "kept": rec, "reason": "every piece is below the size"}
    return mask, rec


def drop_faces(V: np.ndarray, F: np.ndarray, drop: np.ndarray, *arrays):
    """(V, F, *arrays) without the faces ``drop`` (F,) bool and the vertices no face uses any more (per-vertex
    ``arrays``, each (V, k) or None, follow them), and the (V_old,) map old -> new vertex index (-1: dropped)."""
    keep = np.asarray(F)[~np.asarray(drop, dtype=bool)]
    used = np.zeros(len(V), dtype=bool)
    used[keep] = True
    remap = np.cumsum(used) - 1
    remap[~used] = -1
    return (V[used], remap[keep], *[None if a is None else a[used] for a in arrays], remap)


def boundary_edges(F: np.ndarray, n_vertices: int) -> np.ndarray:
    """(B, 2) vertex pairs (low, high) of the edges that only one face of ``F`` has."""
    e = np.sort(np.asarray(F, dtype=np.int64)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    e = e[e[:, 0] != e[:, 1]]
    key, cnt = np.unique(e[:, 0] * np.int64(n_vertices) + e[:, 1], return_counts=True)
    b = key[cnt == 1]
    return np.stack([b // n_vertices, b % n_vertices], axis=1)


def boundary_loops(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The boundary of a mesh with its vertices welded by position (UV and colour seams are no boundary): the welded
    positions (n, 3), the boundary edges (B, 2) on them and each edge's loop label (B,)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    from .topology import welded_faces

    n, Fw = welded_faces(V, F)
    Vw = np.zeros((n, 3))
    Vw[Fw.ravel()] = V[np.asarray(F).ravel()]
    b = boundary_edges(Fw, n)
    if len(b) == 0:
        return Vw, b, np.zeros(0, np.int64)
    _, lab = connected_components(coo_matrix((np.ones(len(b)), (b[:, 0], b[:, 1])), shape=(n, n)), directed=False)
    return Vw, b, lab[b[:, 0]]


def hole_report(V: np.ndarray, F: np.ndarray) -> dict:
    """The boundary loops of a mesh (vertices welded by position): how many, their edges, and the lengths of the
    longest ones as a share of the bounding-box diagonal."""
    if len(F) == 0:
        return {"holes": 0, "boundary_edges": 0}
    Vw, b, loop = boundary_loops(V, F)
    if len(b) == 0:
        return {"holes": 0, "boundary_edges": 0}
    length = np.bincount(np.unique(loop, return_inverse=True)[1].reshape(-1),
                         weights=np.linalg.norm(Vw[b[:, 0]] - Vw[b[:, 1]], axis=1))
    diag = float(np.linalg.norm(V.max(0) - V.min(0))) or 1.0
    rel = np.sort(length / diag)[::-1]
    return {"holes": int(len(rel)), "boundary_edges": int(len(b)),
            "longest": [round(float(x), 4) for x in rel[:5]],
            "small": int((rel < 0.05).sum())}
