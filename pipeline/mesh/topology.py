"""Topology counts of a triangle mesh as given (boundary / non-manifold edges, components)."""

from __future__ import annotations

import numpy as np

__all__ = ["topology_stats", "welded_faces"]


def topology_stats(n_vertices: int, faces: np.ndarray) -> dict[str, int]:
    """Counts used in mesh_meta.json, computed on the index structure as given.

    ``boundary_edges``: edges with one incident face; ``non_manifold_edges``: edges with more
    than two; ``components``: connected components of the faces (through shared vertices);
    ``unreferenced_vertices``: vertices used by no face.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    out = {"vertices": int(n_vertices), "faces": int(len(f))}
    if len(f) == 0:
        out.update(boundary_edges=0, non_manifold_edges=0, components=0,
                   unreferenced_vertices=int(n_vertices))
        return out
    e = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    e = e[e[:, 0] != e[:, 1]]
    _, counts = np.unique(e[:, 0] * np.int64(n_vertices) + e[:, 1], return_counts=True)
    used = np.zeros(n_vertices, dtype=bool)
    used[f.ravel()] = True
    g = coo_matrix((np.ones(len(f) * 2), (np.repeat(f[:, 0], 2), f[:, 1:].ravel())),
                   shape=(n_vertices, n_vertices))
    _, labels = connected_components(g, directed=False)
    out.update(boundary_edges=int((counts == 1).sum()), non_manifold_edges=int((counts > 2).sum()),
               components=int(len(np.unique(labels[used]))),
               unreferenced_vertices=int((~used).sum()))
    return out


def welded_faces(vertices: np.ndarray, faces: np.ndarray) -> tuple[int, np.ndarray]:
    """Faces re-indexed onto unique positions (for topology counts of seam-split meshes)."""
    _, inv = np.unique(np.asarray(vertices), axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    return int(inv.max()) + 1 if len(inv) else 0, inv[faces]
