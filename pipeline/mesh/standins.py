"""Procedural stand-ins for the shared benchmark meshes, for the tests of a clone without ``../shared/``.

Each kind carries the property of a shared mesh that a test relies on (named after it in the file name):
a textured OBJ + MTL + PNG with UV seams (spot), the same untextured (cow) or with UVs but no material
(camel), a missing MTL (vase, beetle), double-sided parts in OBJ groups (chair), near-duplicate vertices
and fins on open panels (beetle), a hole and unreferenced vertices (bunny), unwelded patches (teapot),
off-centre quads and triangles with open pieces (suzanne), more than 20k faces (armadillo). Built from
the parts of :mod:`pipeline.mesh.procedural`; tests derive their expected counts from the files.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
import trimesh

from ..errors import UserError
from .procedural import Part, ellipse, place, toy, write_demo, write_obj

__all__ = ["KINDS", "write_kind"]


def _weld(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    U, inv = np.unique(V, axis=0, return_inverse=True)
    return U, inv.reshape(-1)[F]


def _sphere(sub: int, bumps: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    s = trimesh.creation.icosphere(subdivisions=sub)
    V = np.asarray(s.vertices, float)
    if bumps:
        k = np.random.default_rng(seed).normal(size=(6, 3)) * 3
        V = V * (1 + bumps * np.sin(V @ k.T).mean(1))[:, None]
    return V, np.asarray(s.faces)


def _box(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    b = trimesh.creation.box(bounds=[lo, hi])
    return np.asarray(b.vertices, float), np.asarray(b.faces)


def _kind_vase(out: Path) -> Path:
    """Open at the top, quads with UVs, ``mtllib`` naming an MTL that does not exist."""
    t = np.linspace(0, 1, 17)
    prof = np.r_[[[0.0, 0.0], [0.5, 0.0]], np.c_[0.5 + 0.35 * np.sin(np.pi * t * 1.6), 0.1 + 1.8 * t]]
    V, (t0, q, _), UV = Part("vase", prof, 24, np.eye(4)).polygons()
    return write_obj(out / "vase.obj", V, [(None, t0, t0), (None, q, q)], vt=UV, mtllib="vase.mtl",
                     usemtl="glaze")


def _kind_double_sided_parts(out: Path) -> Path:
    """A chair of boxes, one ``g`` group per part, unwelded, every triangle stored with both windings."""
    parts = {"seat": _box([-0.5, 0.45, -0.5], [0.5, 0.55, 0.5]), "back": _box([-0.5, 0.55, 0.4], [0.5, 1.4, 0.5])}
    for i, (x, z) in enumerate([(-0.45, -0.45), (0.45, -0.45), (-0.45, 0.45), (0.45, 0.45)]):
        parts[f"leg{i}"] = _box([x - 0.05, 0.0, z - 0.05], [x + 0.05, 0.45, z + 0.05])
    vs, blocks, n = [], [], 0
    for name, (V, F) in parts.items():
        vs.append(V)
        blocks.append((name, np.concatenate([F, F[:, ::-1]]) + n, None))
        n += len(V)
    return write_obj(out / "chair.obj", np.concatenate(vs), blocks)


def _kind_messy_cad(out: Path) -> Path:
    """Five panels of a box (open bottom), borders jittered below the merge tolerance, two fins, and an
    ``mtllib`` naming a missing MTL."""
    rng = np.random.default_rng(3)
    V, F = _box([-1, 0, -0.6], [1, 0.8, 0.6])
    m = trimesh.Trimesh(V, F, process=False).subdivide().subdivide()
    V, F = np.asarray(m.vertices, float), np.asarray(m.faces)
    n = trimesh.Trimesh(V, F, process=False).face_normals
    keep = ~(n[:, 1] < -0.9)                                # no bottom panel: boundary edges
    axis = np.argmax(np.abs(n), axis=1)
    side = axis * 2 + (n[np.arange(len(n)), axis] > 0)       # which of the six box faces
    vs, blocks, count = [], [], 0
    for s in np.unique(side[keep]):                         # each panel its own vertices
        Fp = F[keep & (side == s)]
        used, inv = np.unique(Fp, return_inverse=True)
        vs.append(V[used] + rng.normal(size=(len(used), 3)) * 1e-9)
        blocks.append((f"panel{s}", inv.reshape(-1, 3) + count, None))
        count += len(used)
    Vall = np.concatenate(vs)
    fins = []
    for f in blocks[0][1][:2]:                              # a fin on an edge of two panel faces
        Vall = np.concatenate([Vall, [Vall[f[0]] + [0.0, 0.3, 0.3]]])
        fins.append([f[0], f[1], len(Vall) - 1])
    blocks.append(("fins", np.asarray(fins), None))
    return write_obj(out / "beetle.obj", Vall, blocks, mtllib="beetle.mtl", usemtl="paint")


def _kind_holes_unreferenced(out: Path) -> Path:
    V, F = _sphere(3, 0.15)
    F = F[V[F].mean(1)[:, 1] > -0.85]                      # a hole in the base
    extra = np.random.default_rng(1).normal(size=(25, 3)) * 0.1
    return write_obj(out / "bunny.obj", V, [(None, F, None)], extra_vertices=extra)


def _kind_patches(out: Path) -> Path:
    """A pot of four unwelded patches (open at the top) and a spout tube: duplicated positions, boundaries."""
    t = np.linspace(0, 1, 13)
    prof = np.c_[np.r_[0.0, 0.6 + 0.4 * np.sin(np.pi * t)], np.r_[0.0, 1.2 * t]]
    V, F, _ = Part("pot", prof, 32, np.eye(4)).mesh()   # open at the top
    sector = (np.arctan2(V[F].mean(1)[:, 1], V[F].mean(1)[:, 0]) // (np.pi / 2)).astype(int)
    vs, blocks, count = [], [], 0
    for s in np.unique(sector):
        used, inv = np.unique(F[sector == s], return_inverse=True)
        vs.append(V[used])
        blocks.append((f"patch{s}", inv.reshape(-1, 3) + count, None))
        count += len(used)
    tube = Part("spout", np.c_[np.full(6, 0.12), np.linspace(0, 0.7, 6)], 12,
                place([0.8, 0.0, 0.4], [1, 0, 0.8]))
    Vt, Ft, _ = tube.mesh()
    blocks.append(("spout", Ft + count, None))
    return write_obj(out / "teapot.obj", np.concatenate(vs + [Vt]), blocks)


def _kind_toy_uv_seams(out: Path) -> Path:
    """The toy split at UV seams (duplicated positions) with UVs but no material."""
    t = toy(0.6, 64)
    return write_obj(out / "camel.obj", t.vertices, [(None, t.faces, t.faces)], vt=t.uv)


def _kind_toy_untextured(out: Path) -> Path:
    t = toy(0.8, 64)
    V, F = _weld(t.vertices, t.faces)
    return write_obj(out / "cow.obj", V, [(None, F, None)])


def _kind_off_centre_quads(out: Path) -> Path:
    """Quads and triangles, far from the origin, with two open hemispheres ("eyes") beside it."""
    head = Part("head", ellipse(12), 16, place([-2.5, 1.2, 4.1], [0, 1, 0], (1.2, 1.0, 1.1)))
    V, polys, _ = head.polygons()
    V, inv = np.unique(V, axis=0, return_inverse=True)     # welded: quads with triangle fans at the poles
    blocks = [(None, inv.reshape(-1)[p], None) for p in polys]
    for cz in (3.6, 4.6):
        Ve, Fe = _sphere(1)
        used, inv = np.unique(Fe[(Ve[Fe].mean(1)[:, 0] > 0)], return_inverse=True)
        blocks.append(("eye", inv.reshape(-1, 3) + len(V), None))
        V = np.concatenate([V, Ve[used] * 0.25 + [-1.2, 1.6, cz]])
    return write_obj(out / "suzanne.obj", V, blocks)


def _kind_dense(out: Path) -> Path:
    V, F = _sphere(5, 0.1, seed=2)
    return write_obj(out / "armadillo.obj", V, [(None, F, None)])


#: kind -> (writer(out_dir) -> obj path, what it is for)
KINDS: dict[str, tuple[Callable[[Path], Path], str]] = {
    "toy": (lambda out: write_demo(out, "toy"),
            "the textured demo toy as toy.obj/.mtl/.png (UV seams, closed once welded)"),
    "toy-untextured": (_kind_toy_untextured, "the toy welded, no UVs, no material (cow.obj)"),
    "toy-uv-seams": (_kind_toy_uv_seams, "the toy split at UV seams, UVs but no material (camel.obj)"),
    "missing-mtl": (_kind_vase, "an open vase of quads whose mtllib names a missing MTL (vase.obj)"),
    "double-sided-parts": (_kind_double_sided_parts, "box parts in OBJ groups, both windings (chair.obj)"),
    "messy-cad": (_kind_messy_cad, "open panels, near-duplicate vertices, fins, missing MTL (beetle.obj)"),
    "holes-unreferenced": (_kind_holes_unreferenced, "a blob with a hole and unreferenced vertices (bunny.obj)"),
    "patches": (_kind_patches, "unwelded patches and an open spout (teapot.obj)"),
    "off-centre-quads": (_kind_off_centre_quads, "quads and triangles far from the origin, open eyes (suzanne.obj)"),
    "dense": (_kind_dense, "a closed bumpy sphere of 20480 faces (armadillo.obj)"),
}


def write_kind(kind: str, out_dir: str | Path) -> Path:
    """Write the procedural mesh ``kind`` into ``out_dir``; returns the OBJ path."""
    if kind not in KINDS:
        raise UserError(f"unknown procedural mesh '{kind}'; choose one of {', '.join(KINDS)}")
    out = Path(out_dir).expanduser()
    out.mkdir(parents=True, exist_ok=True)
    return KINDS[kind][0](out)
