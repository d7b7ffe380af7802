"""Format dispatch: :func:`load_mesh` reads OBJ (``pipeline.mesh.obj``) and PLY / OFF / STL / GLB / GLTF
(``trimesh.load(process=False)``; a Scene is baked and concatenated; the appearance from
``material.baseColorTexture`` / ``baseColorFactor`` (glTF) or ``image`` / ``diffuse``, and real vertex or
face colours, in ``pipeline.mesh.appearance``'s one representation), then validates the raw arrays: faces exist, indices
in range, coordinates finite, non-zero extent, not every face degenerate. Problems raise
:class:`~pipeline.errors.InputError`. :func:`mesh_content_hash` keys the cache by the file and its side files.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from ..errors import InputError
from ..io.hashing import files_hash
from .appearance import META_KEY, Material, build_appearance, image_key, none_info, with_appearance
from .obj import load_obj, obj_side_files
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



def _part_appearance(m: trimesh.Trimesh):
    """(uv (V, 2) or None, Material or None, vertex colours (V, 3) or None, face colours (F, 3) or None) of
    one part. Colours count only where the file has them (``visual.kind``): trimesh gives every mesh
    default grey ones."""
    vis = m.visual
    uv = mat = vcol = fcol = None
    if isinstance(vis, trimesh.visual.TextureVisuals):
        if vis.uv is not None and np.asarray(vis.uv).shape == (len(m.vertices), 2):
            uv = np.asarray(vis.uv, dtype=np.float64)
        src = vis.material
        if src is not None:
            img = getattr(src, "baseColorTexture", None)
            factor = getattr(src, "baseColorFactor", None)
            color = None
            if factor is not None:
                f = np.asarray(factor, dtype=np.float64).reshape(-1)[:3]
                color = tuple(float(c) for c in (f / 255.0 if f.max() > 1.0 or factor.dtype == np.uint8 else f))
            multiply = True
            if isinstance(src, trimesh.visual.material.SimpleMaterial):
                img, multiply = src.image, False
                diffuse = getattr(src, "diffuse", None)
                color = None if diffuse is None else tuple(float(c) / 255.0 for c in np.asarray(diffuse)[:3])
            if img is not None and img.mode not in ("RGB", "RGBA"):
                img = img.convert("RGBA")
            mat = Material(name=str(getattr(src, "name", None) or "material"), image=img, color=color,
                           multiply=multiply)
    elif isinstance(vis, trimesh.visual.ColorVisuals):
        if vis.kind == "vertex":
            vcol = np.asarray(vis.vertex_colors, dtype=np.float64)[:, :3] / 255.0
        elif vis.kind == "face":
            fcol = np.asarray(vis.face_colors, dtype=np.float64)[:, :3] / 255.0
    return uv, mat, vcol, fcol


def _scene_appearance(V, F, parts, offsets, infos, warnings, notes):
    """Concatenated parts' appearance: (V, F, uv, image, colors, appearance record)."""
    uvs = [i[0] for i in infos]
    imgs = [i[1].image if i[1] is not None else None for i in infos]
    factors = [i[1].color if (i[1] is not None and i[1].multiply) else None for i in infos]
    any_vc = any(i[2] is not None or i[3] is not None for i in infos)
    any_color = any(i[1] is not None and i[1].color is not None and i[1].image is None for i in infos)
    # one image on every part (the same pixels), UVs everywhere, nothing else: as it always was
    if (all(u is not None for u in uvs) and all(im is not None for im in imgs) and not any_vc
            and len({image_key(im) for im in imgs}) == 1
            and all(f is None or tuple(f) == (1.0, 1.0, 1.0) for f in factors)):
        image = imgs[0]
        mats = {i[1].name for i in infos}
        record = {"kind": "texture", "materials": [
            {"name": n, "color": None, "image": "embedded", "image_size": list(image.size),
             "faces": int(sum(len(p.faces) for p, i in zip(parts, infos) if i[1].name == n)), "uses": "image"}
            for n in sorted(mats)], "atlas_size": None, "texture_size": list(image.size), "vertex_colors": False}
        return V, F, np.concatenate(uvs), image, None, record
    if not any(im is not None for im in imgs) and not any_color and not any_vc:
        return V, F, None, None, None, none_info()
    # materials: equal name, pixels and colour -> one (trimesh copies a material per part)
    materials: list[Material] = []
    index: dict[tuple, int] = {}
    face_mat = np.full(len(F), -1, np.int64)
    corner_uv = np.full((len(F), 3, 2), np.nan)
    vcols = np.ones((len(V), 3))
    fcols = None
    for p, (uv, mat, vcol, fcol), (v0, f0) in zip(parts, infos, offsets):
        fs = slice(f0, f0 + len(p.faces))
        if mat is not None:
            key = (mat.name, image_key(mat.image) if mat.image is not None else None, mat.color, mat.multiply)
            face_mat[fs] = index.setdefault(key, len(index))
            if index[key] == len(materials):
                materials.append(mat)
        if uv is not None:
            corner_uv[fs] = uv[np.asarray(p.faces)]
        if vcol is not None:
            vcols[v0:v0 + len(p.vertices)] = vcol
        if fcol is not None:
            if fcols is None:
                fcols = np.ones((len(F), 3, 3))
            fcols[fs] = fcol[:, None, :]
    corner_colors = None
    if fcols is not None:  # face colours win; vertex colours of the other parts go per corner too
        corner_colors = np.where(np.isnan(fcols), 1.0, fcols)
        vc_corner = vcols[F]
        has_f = np.zeros(len(F), bool)
        for p, i, (v0, f0) in zip(parts, infos, offsets):
            has_f[f0:f0 + len(p.faces)] = i[3] is not None
        corner_colors[~has_f] = vc_corner[~has_f]
    V2, F2, app = build_appearance(V, F, face_mat, materials, corner_uv=corner_uv,
                                   vertex_colors=vcols if any_vc and corner_colors is None else None,
                                   corner_colors=corner_colors)
    notes += app.info.pop("notes", [])
    return V2, F2, app.uv, app.image, app.colors, app.info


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

    vs, fs, infos, offsets = [], [], [], []
    off = foff = 0
    for p in parts:
        v = np.asarray(p.vertices, dtype=np.float64)
        f = np.asarray(p.faces, dtype=np.int64)
        if f.ndim != 2 or f.shape[1] != 3:
            raise InputError(f"faces are not triangles ({f.shape}) in {path}")
        if ((f < 0) | (f >= len(v))).any():
            bad = int(((f < 0) | (f >= len(v))).any(axis=1).sum())
            raise InputError(f"{bad} faces reference vertices outside 0..{len(v) - 1} in {path}")
        infos.append(_part_appearance(p))
        vs.append(v)
        fs.append(f + off)
        offsets.append((off, foff))
        off += len(v)
        foff += len(f)
    V = np.concatenate(vs)
    F = np.concatenate(fs)
    if not np.isfinite(V).all():
        i = int(np.flatnonzero(~np.isfinite(V).all(axis=1))[0])
        raise InputError(f"vertex {i} has a non-finite coordinate {V[i].tolist()} in {path}")

    stats = topology_stats(len(V), F)
    stats["duplicate_positions"] = int(len(V) - len(np.unique(V, axis=0)))
    V, F, uv, image, colors, appearance = _scene_appearance(V, F, parts, offsets, infos, warnings, notes)
    return with_appearance(V, F, uv, image, colors, {
        "format": path.suffix.lower().lstrip("."), "stats": stats, "warnings": warnings, "notes": notes,
        "appearance": appearance})


def _check_geometry(mesh: trimesh.Trimesh, path: Path) -> None:
    V = np.asarray(mesh.vertices)
    F = np.asarray(mesh.faces)
    mask = np.zeros(len(V), bool)
    mask[F.ravel()] = True
    used = V[mask]
    ext = used.max(axis=0) - used.min(axis=0)
    diag = float(np.linalg.norm(ext))
    if not diag > 0:
        raise InputError(f"mesh has zero extent (all vertices at one point) in {path}")
    area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    if not (area2 > 1e-12 * diag * diag).any():
        raise InputError(f"all {len(F)} faces have zero area (vertices coincident or collinear) in {path}")


def load_mesh(path) -> trimesh.Trimesh:
    """Load and validate a mesh file; one clear :class:`InputError` line for bad input.

    Returns a ``trimesh.Trimesh`` built with ``process=False`` (nothing merged; vertices split only where
    an atlas UV or a colour differs), with ``visual`` a ``TextureVisuals`` (per-vertex ``uv``,
    ``material.image``: the texture or atlas) when there is one, and ``metadata[META_KEY]`` = {format,
    stats (as stored), warnings, notes, textured, colors ((V, 3) in [0, 1] or None), appearance (the
    record of ``pipeline.mesh.appearance``)}.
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


