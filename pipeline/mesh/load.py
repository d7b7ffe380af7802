"""Format dispatch: :func:`load_mesh` reads OBJ (``pipeline.mesh.obj``) and PLY / OFF / STL / GLB / GLTF
(``trimesh.load(process=False)``; a Scene is baked and concatenated; textures from
``material.baseColorTexture`` or ``material.image``), then validates the raw arrays: faces exist, indices
in range, coordinates finite, non-zero extent, not every face degenerate. Problems raise
:class:`~pipeline.errors.InputError`. :func:`mesh_content_hash` keys the cache by the file and its side files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from ..errors import InputError
from ..io.hashing import files_hash
from .obj import META_KEY, load_obj, obj_side_files
from .topology import topology_stats

__all__ = ["SUPPORTED_EXTENSIONS", "META_KEY", "load_mesh", "mesh_content_hash"]

SUPPORTED_EXTENSIONS = (".obj", ".ply", ".off", ".stl", ".glb", ".gltf")


def mesh_content_hash(path: str | Path, n: int = 16) -> str:
    """Hash of the mesh file's bytes plus, for OBJ, the MTL and texture files it references.

    Raises:
        InputError: the path does not exist, is not a regular file, or cannot be read.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"mesh file not found: {p}")
    if not p.is_file():
        raise InputError(f"mesh path is not a file: {p}")
    try:
        sides = obj_side_files(p) if p.suffix.lower() == ".obj" else []
        return files_hash([p, *sides], n=n)
    except OSError as e:
        raise InputError(f"cannot read mesh file {p}: {e.strerror}") from None



def _part_texture(m: trimesh.Trimesh):
    """(uv, image) of a part when it really has a texture image, else (None, None)."""
    vis = m.visual
    if not isinstance(vis, trimesh.visual.TextureVisuals) or vis.uv is None:
        return None, None
    uv = np.asarray(vis.uv, dtype=np.float64)
    if uv.shape != (len(m.vertices), 2):
        return None, None
    mat = vis.material
    img = getattr(mat, "baseColorTexture", None)
    if img is None and isinstance(mat, trimesh.visual.material.SimpleMaterial):
        img = mat.image
    if img is None:
        return None, None
    return uv, img


def _load_trimesh(path: Path) -> trimesh.Trimesh:
    warnings: list[str] = []
    notes: list[str] = []
    if path.stat().st_size == 0:
        raise InputError(f"mesh file is empty: {path}")
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"could not read mesh file {path}: {msg}") from None
    if isinstance(loaded, trimesh.Scene):
        parts = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        if len(loaded.geometry) > 1:
            notes.append(f"concatenated {len(parts)} mesh parts of the scene")
    elif isinstance(loaded, trimesh.Trimesh):
        parts = [loaded] if len(loaded.faces) else []
    else:
        parts = []
    if isinstance(loaded, trimesh.Scene) and not loaded.geometry:
        raise InputError(f"could not read any mesh data from {path} (unreadable, or not a "
                        f"{path.suffix.lower()} file)")
    if not parts:
        kind = type(loaded).__name__
        verts = None if isinstance(loaded, trimesh.Scene) else getattr(loaded, "vertices", None)
        n = 0 if verts is None else len(verts)
        raise InputError(f"mesh has no faces ({kind}{f' with {n} vertices' if n else ''}; "
                        f"a point cloud or an unreadable file?): {path}")

    vs, fs, uvs, imgs = [], [], [], []
    off = 0
    for p in parts:
        v = np.asarray(p.vertices, dtype=np.float64)
        f = np.asarray(p.faces, dtype=np.int64)
        if f.ndim != 2 or f.shape[1] != 3:
            raise InputError(f"faces are not triangles ({f.shape}) in {path}")
        if ((f < 0) | (f >= len(v))).any():
            bad = int(((f < 0) | (f >= len(v))).any(axis=1).sum())
            raise InputError(f"{bad} faces reference vertices outside 0..{len(v) - 1} in {path}")
        uv, img = _part_texture(p)
        vs.append(v)
        fs.append(f + off)
        uvs.append(uv)
        imgs.append(img)
        off += len(v)
    V = np.concatenate(vs)
    F = np.concatenate(fs)
    if not np.isfinite(V).all():
        i = int(np.flatnonzero(~np.isfinite(V).all(axis=1))[0])
        raise InputError(f"vertex {i} has a non-finite coordinate {V[i].tolist()} in {path}")

    textured = False
    uv = image = None
    distinct = {id(i) for i in imgs if i is not None}
    if distinct:
        same_bytes = len({i.tobytes() for i in imgs if i is not None}) == 1
        if all(u is not None for u in uvs) and (len(distinct) == 1 or same_bytes):
            textured = True
            uv = np.concatenate(uvs)
            image = next(i for i in imgs if i is not None)
        elif len(distinct) > 1:
            warnings.append(f"{len(distinct)} parts with different textures: texture dropped, "
                            "geometry kept")
        else:
            warnings.append("only some parts are textured: texture dropped, geometry kept")

    stats = topology_stats(len(V), F)
    stats["duplicate_positions"] = int(len(V) - len(np.unique(V, axis=0)))
    if textured:
        if image.mode not in ("RGB", "RGBA"):
            image = image.convert("RGBA")
        mesh = trimesh.Trimesh(vertices=V, faces=F, process=False, validate=False,
                               visual=trimesh.visual.TextureVisuals(uv=uv, image=image))
    else:
        mesh = trimesh.Trimesh(vertices=V, faces=F, process=False, validate=False)
    mesh.metadata[META_KEY] = {"format": path.suffix.lower().lstrip("."), "stats": stats,
                               "warnings": warnings, "notes": notes, "textured": textured}
    return mesh


def _check_geometry(mesh: trimesh.Trimesh, path: Path) -> None:
    V = np.asarray(mesh.vertices)
    F = np.asarray(mesh.faces)
    used = V[np.unique(F)]
    ext = used.max(axis=0) - used.min(axis=0)
    diag = float(np.linalg.norm(ext))
    if not diag > 0:
        raise InputError(f"mesh has zero extent (all vertices at one point) in {path}")
    area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    if not (area2 > 1e-12 * diag * diag).any():
        raise InputError(f"all {len(F)} faces have zero area (vertices coincident or collinear) in {path}")


def load_mesh(path) -> trimesh.Trimesh:
    """Load and validate a mesh file; one clear :class:`InputError` line for bad input.

    Returns a ``trimesh.Trimesh`` built with ``process=False`` (nothing merged or dropped), with
    ``visual`` a ``TextureVisuals`` (per-vertex ``uv``, ``material.image``) when a texture image was
    found, and ``metadata[META_KEY]`` = {format, stats (as stored), warnings, notes, textured}.
    """
    path = Path(path).expanduser()
    if not path.exists():
        raise InputError(f"mesh file not found: {path}")
    if path.is_dir():
        raise InputError(f"mesh path is a directory, expected a mesh file: {path}")
    ext = path.suffix.lower()
    if ext not in SUPPORTED_EXTENSIONS:
        raise InputError(f"unsupported mesh format '{ext or path.name}' for {path}; "
                        f"use one of {', '.join(SUPPORTED_EXTENSIONS)}")
    try:
        mesh = load_obj(path) if ext == ".obj" else _load_trimesh(path)
    except OSError as exc:
        raise InputError(f"could not read mesh file {path}: {exc.strerror or exc}") from None
    _check_geometry(mesh, path)
    mesh.metadata[META_KEY]["source"] = str(path.resolve())
    return mesh


