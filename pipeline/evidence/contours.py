"""Exact contour generators of the mesh: the 3D curves a view's contour lines come from, without lifting.

For an eye ``c`` the contour generator is the zero set of ``g(p) = n(p) . (p - c)`` on the surface, with
``n`` the (smoothed, linearly interpolated) vertex normals: where the surface turns from facing the eye to
facing away, which is what a hidden-line render draws as the view's contours, seen or hidden. Per triangle
whose vertices change sign the zero set is one segment between two edge crossings; segments that share a
crossed edge are chained into polylines (a walk over the crossed edges, each on at most two such triangles).
The polylines are resampled by arc length, smoothed, split until a cubic Bézier passes within ``fit_tol``
(:func:`pipeline.evidence.chains.fit_pieces`), and pieces shorter than ``min_length`` are dropped.

Unlike the lifted outlines (:func:`pipeline.evidence.outlines.outline_curves`), these curves lie exactly on
the mesh, do not zigzag in depth and include the hidden parts of each view's contours. A contour piece of one
training view is a line in that view and its neighbours; the final choice (:mod:`pipeline.optimize.select`)
finds the pieces that many views draw.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
import trimesh

from .chains import _moving_average, fit_bezier, fit_pieces, suppress_duplicates

__all__ = ["weld_seams", "smoothed_vertex_normals", "contour_generator", "mesh_contour_curves"]


def smoothed_vertex_normals(mesh: trimesh.Trimesh, iters: int) -> np.ndarray:
    """(V, 3) unit vertex normals (area-weighted), averaged ``iters`` times with the mean of the vertex's
    neighbours (half and half), so that scan noise does not break the contours into tiny loops."""
    n = np.asarray(mesh.vertex_normals, dtype=np.float64).copy()
    if iters <= 0:
        return n
    adj = mesh.edges_sparse.astype(np.float64)
    deg = np.maximum(np.asarray(adj.sum(axis=1)).ravel(), 1.0)
    for _ in range(iters):
        n = 0.5 * n + 0.5 * (adj @ n) / deg[:, None]
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    return n


def contour_generator(mesh: trimesh.Trimesh, normals: np.ndarray, eye: np.ndarray) -> list[np.ndarray]:
    """The contour generator of ``mesh`` for an eye at ``eye`` (3,), with vertex ``normals`` (V, 3):
    a list of ordered polylines (M_i, 3), M_i >= 2, in the mesh's frame."""
    V = np.asarray(mesh.vertices, dtype=np.float64)
    g = np.einsum("ij,ij->i", normals, V - np.asarray(eye, dtype=np.float64))
    front = g > 0
    edges, face_edges = mesh.edges_unique, mesh.faces_unique_edges
    crossed = front[edges[:, 0]] != front[edges[:, 1]]
    fc = crossed[face_edges]
    faces = np.flatnonzero(fc.sum(axis=1) == 2)
    if len(faces) == 0:
        return []
    pairs = np.sort(np.where(fc[faces], face_edges[faces], -1), axis=1)[:, 1:]  # the two crossed edges
    ids, link = np.unique(pairs, return_inverse=True)
    link = link.reshape(-1, 2)
    a, b = edges[ids, 0], edges[ids, 1]
    t = g[a] / (g[a] - g[b])
    points = V[a] + t[:, None] * (V[b] - V[a])
    neighbours: list[list[int]] = [[] for _ in range(len(ids))]
    for u, v in link.tolist():
        neighbours[u].append(v)
        neighbours[v].append(u)
    seen = np.zeros(len(ids), dtype=bool)
    ends = [i for i, nb in enumerate(neighbours) if len(nb) == 1]  # open chains first, then the loops
    polylines = []
    for start in ends + list(range(len(ids))):
        if seen[start]:
            continue
        path, cur = [start], start
        seen[start] = True
        while True:
            nxt = [w for w in neighbours[cur] if not seen[w]]
            if not nxt:
                break
            cur = nxt[0]
            seen[cur] = True
            path.append(cur)
        if len(path) >= 2:
            polylines.append(points[path])
    return polylines


def weld_seams(mesh: trimesh.Trimesh, max_angle_deg: float = 30.0) -> trimesh.Trimesh:
    """``mesh`` with coincident vertices (to 1e-7) joined where their normals agree within ``max_angle_deg``:
    UV seams and split smooth patches become one surface, so that contours run across them; the copies of a
    crease (normals apart) stay split. Vertex positions and count are kept (copies just lose their faces)."""
    V = np.asarray(mesh.vertices, dtype=np.float64)
    normals = np.asarray(mesh.vertex_normals, dtype=np.float64)
    _, group = np.unique(np.round(V / 1e-7).astype(np.int64), axis=0, return_inverse=True)
    group = group.ravel()
    order = np.argsort(group, kind="stable")
    first = np.flatnonzero(np.r_[True, group[order][1:] != group[order][:-1]])
    last = np.r_[first[1:], len(order)]
    target = np.arange(len(V))
    cos = np.cos(np.radians(max_angle_deg))
    shared = last - first > 1  # only positions held by several vertices have copies to join
    for a, b in zip(first[shared], last[shared]):
        copies = order[a:b]
        for k, i in enumerate(copies[1:], start=1):      # each copy joins the first earlier one it agrees with
            for j in copies[:k]:
                if target[j] == j and normals[i] @ normals[j] >= cos:
                    target[i] = j
                    break
    return trimesh.Trimesh(V, target[np.asarray(mesh.faces)], process=False)


def _resample(x: np.ndarray, step: float) -> np.ndarray | None:
    """An ordered polyline (M, 3) resampled every ``step`` of arc length; None when under 3 steps long."""
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(x, axis=0), axis=1))])
    if cum[-1] < 3 * step:
        return None
    u = np.linspace(0.0, cum[-1], int(cum[-1] / step) + 1)
    return np.stack([np.interp(u, cum, x[:, k]) for k in range(3)], axis=1)


def mesh_contour_curves(V: np.ndarray, F: np.ndarray, eyes: Sequence[np.ndarray], n_curves: int = 400, *,
                        normal_smoothing: int = 3, step: float = 0.01, smooth: int = 3, fit_tol: float = 0.02,
                        min_length: float = 0.15, nms_dist: float = 0.02, nms_overlap: float = 0.5
                        ) -> torch.Tensor:
    """Cubic Béziers along the contour generators of the mesh ``V`` (V, 3), ``F`` (F, 3) for every eye
    (3,) in ``eyes``: at most ``n_curves``, longest first, none shorter than ``min_length`` (world units)
    and none lying mostly (``> nms_overlap`` of its 32 samples) within ``nms_dist`` of a longer one (the same
    contour piece seen from neighbouring eyes). Polylines are resampled every ``step``, averaged over
    ``smooth`` points and split until a curve passes within ``fit_tol`` of them; seams are welded first
    (:func:`weld_seams`). Returns (k, 4, 3) float32."""
    mesh = trimesh.Trimesh(np.asarray(V, dtype=np.float64), np.asarray(F, dtype=np.int64), process=False)
    mesh = weld_seams(mesh)
    normals = smoothed_vertex_normals(mesh, normal_smoothing)
    pieces = []  # (length, samples (32, 3), points of the piece)
    for eye in eyes:
        for poly in contour_generator(mesh, normals, eye):
            x = _resample(poly, step)
            if x is None:
                continue
            x = _moving_average(x, smooth)
            pieces += [(length, samples, x[a:b]) for samples, length, a, b in
                       fit_pieces(x, fit_tol=fit_tol, min_points=6, min_length=min_length)]
    order = sorted(range(len(pieces)), key=lambda i: (-pieces[i][0], i))
    taken = suppress_duplicates([p[1] for p in pieces], order, n_curves, nms_dist, nms_overlap)
    if not taken:
        return torch.zeros((0, 4, 3), dtype=torch.float32)
    return torch.from_numpy(np.stack([fit_bezier(pieces[i][2]) for i in taken]).astype(np.float32))
