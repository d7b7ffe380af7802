"""Procedural meshes with the troubles of meshes from the wild, for the tests of CleanMesh and the render targets
(built from :mod:`pipeline.mesh.procedural`).

* :func:`scan_like`: the textured toy of ``make demo`` as a photogrammetry run leaves it: ``n_floaters`` small
  loose fragments (tetrahedra 0.1-0.5 % of the bounding-box diagonal across, 0.5-3 % off the surface) with UVs
  into the texture, and a hole (the faces around one point of the body removed).
* :func:`shell_with_parts`: a CAD-like assembly, a box shell (a sheet with a lattice of windows) holding
  ``n_parts`` boxes of several sizes inside, some seen through the windows: its hidden-line drawings are a
  tangle of the parts' edges through the walls.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from .procedural import toy, write_obj, write_textured_obj

__all__ = ["scan_like", "shell_with_parts"]


def scan_like(out_dir: str | Path, n_floaters: int = 30, seed: int = 0) -> tuple[Path, dict]:
    """``scan.obj`` (+ .mtl, .png) in ``out_dir``; returns its path and what was put in: ``{"floaters", "floater_faces",
    "hole_faces"}``."""
    rng = np.random.default_rng(seed)
    t = toy(detail=0.6, texture_size=256)
    V, F, uv = t.vertices, t.faces, t.uv
    diag = float(np.linalg.norm(V.max(0) - V.min(0)))
    body = t.part_faces[0][1]
    centre = V[F[body].reshape(-1)].mean(0)
    top = V[F[body]].mean(1)
    probe = top[np.argmax(top[:, 1] - 0.3 * np.abs(top[:, 2] - centre[2]))]   # a point on the back
    hole = np.zeros(len(F), dtype=bool)
    hole[body] = np.linalg.norm(top - probe, axis=1) < 0.04 * diag
    F = F[~hole]
    tet = trimesh.creation.icosphere(subdivisions=0)   # 20 faces; a tetrahedron is too few to look like dust
    tet = trimesh.Trimesh(np.asarray(tet.vertices) * np.array([1.0, 0.6, 0.8]), tet.faces)
    vs, fs, uvs, n = [V], [F], [uv], len(V)
    surf_pts = V[rng.choice(len(V), n_floaters, replace=False)]
    for p in surf_pts:
        off = rng.normal(size=3)
        c = p + off / np.linalg.norm(off) * rng.uniform(0.005, 0.03) * diag
        size = rng.uniform(0.001, 0.005) * diag / 2.0
        vs.append(c + np.asarray(tet.vertices) * size)
        fs.append(np.asarray(tet.faces) + n)
        uvs.append(np.tile(rng.uniform(0.05, 0.95, size=(1, 2)), (len(tet.vertices), 1)))
        n += len(tet.vertices)
    path = write_textured_obj(out_dir, "scan", np.concatenate(vs), np.concatenate(fs), np.concatenate(uvs), t.texture)
    return path, {"floaters": n_floaters, "floater_faces": n_floaters * len(tet.faces), "hole_faces": int(hole.sum())}


def _grid_side(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The unit square [0, 1]^2 in n x n cells: (vertices (n+1)^2, 2), cell corners (n^2, 4) counter-clockwise."""
    g = np.linspace(0.0, 1.0, n + 1)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    cells = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1).reshape(-1, 4)
    return np.c_[uu.ravel(), vv.ravel()], cells


def shell_with_parts(out_dir: str | Path, n_parts: int = 32, seed: int = 0, cells: int = 6) -> tuple[Path, dict]:
    """``assembly.obj`` in ``out_dir``: a box shell 2 x 1 x 1 of ``cells`` x ``cells`` quads a side (windows: every
    other inner cell left open) and ``n_parts`` fins inside; returns its path and
    ``{"parts", "shell_faces"}``."""
    rng = np.random.default_rng(seed)
    half = np.array([1.0, 0.5, 0.5])
    uv, quads = _grid_side(cells)
    i, j = np.meshgrid(np.arange(cells), np.arange(cells), indexing="ij")
    window = ((i + j) % 2 == 0) & (i > 0) & (j > 0) & (i < cells - 1) & (j < cells - 1)   # a lattice of windows
    vs, fs, n = [], [], 0
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u_ax, v_ax = [k for k in range(3) if k != axis]
            P = np.zeros((len(uv), 3))
            P[:, axis] = sign * half[axis]
            P[:, u_ax] = (2.0 * uv[:, 0] - 1.0) * half[u_ax]
            P[:, v_ax] = (2.0 * uv[:, 1] - 1.0) * half[v_ax]
            keep = quads[~window.ravel()]
            tri = np.concatenate([keep[:, [0, 1, 2]], keep[:, [0, 2, 3]]])
            vs.append(P)
            fs.append(tri + n)
            n += len(P)
    shell_faces = sum(len(f) for f in fs)
    for k in range(n_parts):  # fins across the shell (an engine's cooling fins), each a thin plate, seen through
        x = -0.9 + 1.8 * (k + 0.5) / n_parts        # ... the windows and drawn through the walls everywhere else
        part = trimesh.creation.box(extents=[0.02, rng.uniform(0.6, 0.85), rng.uniform(0.6, 0.85)])
        part.apply_transform(trimesh.transformations.rotation_matrix(rng.uniform(-0.3, 0.3), [1.0, 0.0, 0.0]))
        vs.append(np.asarray(part.vertices) + [x, 0.0, 0.0])
        fs.append(np.asarray(part.faces) + n)
        n += len(part.vertices)
    path = write_obj(Path(out_dir) / "assembly.obj", np.concatenate(vs), [(None, np.concatenate(fs), None)])
    return path, {"parts": n_parts, "shell_faces": shell_faces}
