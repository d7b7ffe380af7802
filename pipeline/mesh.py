"""Mesh cleanup stage: load, validate, repair (pymeshlab), normalise, decimate a render copy.

``clean_mesh(path)`` is the whole stage (the luigi task ``CleanMesh`` just calls it and
:func:`write_clean_mesh`).

Loading
    * OBJ files are read by our own small parser (:func:`_read_obj`). trimesh's OBJ loader silently
      drops unreferenced vertices, splits vertices by normal index (a flat-shaded OBJ becomes a
      triangle soup), and crashes or drops faces on bad indices, so neither the "as stored" counts
      nor the validation could be trusted through it. Polygons are fan-triangulated; ``vt``
      indices are kept; the ``mtllib``/``usemtl``/``map_Kd`` chain is resolved by hand and the
      image opened with PIL.
    * PLY / OFF / STL / GLB / GLTF go through ``trimesh.load(process=False)``; a Scene is baked
      (transforms applied) and concatenated; textures come from ``material.baseColorTexture``
      (glTF) or ``material.image``.
    * Every format is validated on the raw arrays: faces exist, indices in range, coordinates
      finite, non-zero extent, not every face degenerate. Problems raise :class:`UserError`.

Repair (pymeshlab, counts before/after logged)
    remove unreferenced vertices -> weld duplicate vertices -> merge vertices closer than
    ``merge_tolerance`` x bbox diagonal -> remove zero-area faces -> remove duplicate faces (also
    the opposite-winding copies of double-sided meshes) -> repair non-manifold edges (remove
    faces) and vertices (split), repeated until clean -> remove unreferenced vertices.

    Textured meshes carry per-vertex UVs (vertices split at UV seams). Welding by position would
    merge the two sides of a seam and lose UVs, so for them welding is done in numpy on the pair
    (position, UV) and the tolerance merge is skipped. The original vertex index rides through
    pymeshlab in the per-vertex quality, so UVs are looked up exactly afterwards, also for vertices
    that pymeshlab created by splitting non-manifold vertices.

Frame
    The result is in the normalised frame of :func:`pipeline.cameras.normalization` (bbox centre,
    largest vertex norm 1); ``original = normalised * scale + center``.

Decimation
    Meshes with more than ``decimate_above`` faces get a decimated copy (quadric edge collapse to
    ``decimate_target`` faces) for rendering only; textured meshes use the texture-aware variant
    on wedge UVs. The full-resolution cleaned mesh stays the geometric reference.

pymeshlab is imported lazily inside functions: importing it before ``bpy`` breaks ``bpy``.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np
import trimesh

from pipeline.cache import atomic_open, atomic_write_text
from pipeline.cameras import normalization
from pipeline.errors import UserError

if TYPE_CHECKING:  # pragma: no cover
    import PIL.Image

__all__ = ["CleanResult", "SUPPORTED_EXTENSIONS", "load_mesh", "clean_mesh", "write_clean_mesh",
           "topology_stats"]

logger = logging.getLogger(__name__)

SUPPORTED_EXTENSIONS = (".obj", ".ply", ".off", ".stl", ".glb", ".gltf")

#: key under ``Trimesh.metadata`` where :func:`load_mesh` leaves what it found
META_KEY = "wir3d_load"

#: pymeshlab's "Split Vertices" detaches the faces around a non-manifold edge and keeps every
#: face (the surface, hence distances and renders, stays the same); "Remove Faces" punches holes
#: (chair: 54 faces, beetle: 45 faces lost).
_NON_MANIFOLD_EDGE_METHOD = "Split Vertices"


@dataclass
class CleanResult:
    """Output of :func:`clean_mesh` (all geometry in the normalised frame)."""

    vertices: np.ndarray      # (V, 3) float64
    faces: np.ndarray         # (F, 3) int64
    uv: np.ndarray | None     # (V, 2) per-vertex UVs (split at seams) or None
    texture: "PIL.Image.Image | None"
    center: np.ndarray        # (3,) original bbox centre
    scale: float              # original = normalised * scale + center
    meta: dict                # what goes into mesh_meta.json
    # render copy (decimated when faces > decimate_above, else the same arrays)
    render_vertices: np.ndarray | None = None
    render_faces: np.ndarray | None = None
    render_uv: np.ndarray | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def textured(self) -> bool:
        return self.uv is not None and self.texture is not None

    def to_original(self, points: np.ndarray) -> np.ndarray:
        """Normalised-frame points -> original mesh coordinates."""
        return np.asarray(points, dtype=np.float64) * self.scale + self.center


# ----------------------------------------------------------------------------------------------
# topology statistics
# ----------------------------------------------------------------------------------------------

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


def _welded_faces(vertices: np.ndarray, faces: np.ndarray) -> tuple[int, np.ndarray]:
    """Faces re-indexed onto unique positions (for topology counts of seam-split meshes)."""
    _, inv = np.unique(np.asarray(vertices), axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    return int(inv.max()) + 1 if len(inv) else 0, inv[faces]


# ----------------------------------------------------------------------------------------------
# OBJ reader
# ----------------------------------------------------------------------------------------------

_OBJ_KNOWN = {"vn", "vp", "o", "g", "s", "l", "p", "cstype", "deg", "bmat", "step", "curv", "curv2",
              "surf", "parm", "trim", "hole", "scrv", "sp", "end", "con", "mg", "lod", "usemap",
              "maplib", "shadow_obj", "trace_obj", "ctech", "stech", "bevel", "c_interp", "d_interp"}


@dataclass
class _RawObj:
    v: np.ndarray               # (Nv, 3)
    vt: np.ndarray | None       # (Nt, 2)
    tri_v: np.ndarray           # (F, 3) 0-based vertex indices
    tri_t: np.ndarray           # (F, 3) 0-based vt indices, -1 where the corner has none
    tri_mtl: np.ndarray         # (F,) index into mtl_names, -1 = no usemtl
    mtl_names: list[str]
    mtllibs: list[str]
    n_polygons: int
    n_short_faces: int          # 'f' lines with fewer than 3 corners (dropped)


def _obj_index(tok: str, n_sofar: int) -> int:
    """OBJ 1-based / negative-relative index -> 0-based; 0 and garbage -> ValueError."""
    i = int(tok)
    if i > 0:
        return i - 1
    if i < 0:
        return n_sofar + i
    raise ValueError("index 0")


def _read_obj(path: Path) -> _RawObj:
    data = path.read_bytes()
    if not data.strip():
        raise UserError(f"mesh file is empty: {path}")
    if b"\x00" in data:
        raise UserError(f"not a text OBJ file (binary data): {path}")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    text = text.replace("\\\r\n", " ").replace("\\\n", " ")

    v: list[tuple[float, float, float]] = []
    vt: list[tuple[float, float]] = []
    tri_v: list[tuple[int, int, int]] = []
    tri_t: list[tuple[int, int, int]] = []
    tri_mtl: list[int] = []
    face_line: list[int] = []
    mtl_names: list[str] = []
    mtl_index: dict[str, int] = {}
    mtllibs: list[str] = []
    cur_mtl = -1
    n_poly = n_short = n_known = n_unknown = 0

    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        key = parts[0]
        try:
            if key == "v":
                v.append((float(parts[1]), float(parts[2]), float(parts[3])))
            elif key == "vt":
                vt.append((float(parts[1]), float(parts[2]) if len(parts) > 2 else 0.0))
            elif key == "f":
                corners = parts[1:]
                if len(corners) < 3:
                    n_short += 1
                    continue
                nv, nt = len(v), len(vt)
                cv, ct = [], []
                for c in corners:
                    s = c.split("/")
                    cv.append(_obj_index(s[0], nv))
                    ct.append(_obj_index(s[1], nt) if len(s) > 1 and s[1] else -1)
                if -1 in ct:
                    ct = [-1] * len(cv)
                n_poly += 1
                for k in range(1, len(cv) - 1):
                    tri_v.append((cv[0], cv[k], cv[k + 1]))
                    tri_t.append((ct[0], ct[k], ct[k + 1]))
                    tri_mtl.append(cur_mtl)
                    face_line.append(lineno)
            elif key == "usemtl":
                name = line.strip()[6:].strip()
                if name not in mtl_index:
                    mtl_index[name] = len(mtl_names)
                    mtl_names.append(name)
                cur_mtl = mtl_index[name]
            elif key == "mtllib":
                mtllibs.append(line.strip()[6:].strip())
            elif key in _OBJ_KNOWN:
                n_known += 1
            else:
                n_unknown += 1
        except (ValueError, IndexError) as exc:
            what = {"v": "vertex", "vt": "texture coordinate", "f": "face"}.get(key, key)
            raise UserError(f"malformed {what} on line {lineno} of {path}: {line.strip()[:60]!r} "
                            f"({exc})") from None

    if not v:
        if n_known == 0 and not vt:
            raise UserError(f"not a readable OBJ file (no OBJ statements found): {path}")
        raise UserError(f"mesh has no vertices: {path}")
    if not tri_v:
        raise UserError(f"mesh has no faces (only {len(v)} vertices: a point cloud or line set?): {path}")

    V = np.asarray(v, dtype=np.float64)
    Fv = np.asarray(tri_v, dtype=np.int64)
    Ft = np.asarray(tri_t, dtype=np.int64)
    lines = np.asarray(face_line)
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise UserError(f"vertex {i + 1} has a non-finite coordinate {V[i].tolist()} "
                        f"({int(bad.sum())} such vertex/vertices) in {path}")
    bad_f = ((Fv < 0) | (Fv >= len(V))).any(axis=1)
    if bad_f.any():
        i = int(np.flatnonzero(bad_f)[0])
        raise UserError(f"face on line {lines[i]} references a vertex outside 1..{len(V)} "
                        f"({int(bad_f.sum())} bad face(s)) in {path}")
    has_t = (Ft >= 0).all(axis=1)
    bad_t = has_t & ((Ft >= len(vt)) | (Ft < 0)).any(axis=1) if len(Ft) else np.zeros(0, bool)
    if bad_t.any():
        i = int(np.flatnonzero(bad_t)[0])
        raise UserError(f"face on line {lines[i]} references a texture coordinate outside "
                        f"1..{len(vt)} in {path}")
    return _RawObj(v=V, vt=np.asarray(vt, dtype=np.float64).reshape(-1, 2) if vt else None,
                   tri_v=Fv, tri_t=Ft, tri_mtl=np.asarray(tri_mtl, dtype=np.int64),
                   mtl_names=mtl_names, mtllibs=mtllibs, n_polygons=n_poly, n_short_faces=n_short)


def _parse_mtl_file(mtl_path: Path) -> dict[str, str | None]:
    """material name -> texture file named by its map_Kd (None if it has none)."""
    mats: dict[str, str | None] = {}
    cur = None
    for line in mtl_path.read_text(errors="replace").splitlines():
        parts = line.split()
        if not parts:
            continue
        k = parts[0].lower()
        if k == "newmtl":
            cur = line.strip()[6:].strip()
            mats[cur] = None
        elif k == "map_kd" and cur is not None:
            rest = line.strip()[6:].strip()
            # options like "-s 1 1 1 tex.png": the whole rest if it is a file, else the last token
            cand = rest if (mtl_path.parent / rest).is_file() else rest.split()[-1]
            mats[cur] = cand
    return mats


def obj_side_files(path: str | Path) -> list[Path]:
    """The existing MTL files an OBJ names (``mtllib``) and the texture images those name (``map_Kd``).

    Cheap (only ``mtllib`` lines are read from the OBJ); used for the mesh's content hash.
    """
    path = Path(path)
    out: list[Path] = []
    try:
        with open(path, "r", errors="replace") as f:
            names = [line.strip()[6:].strip() for line in f if line.startswith("mtllib")]
    except OSError:
        return out
    for lib in names:
        for name in ([lib] if (path.parent / lib).is_file() else lib.split()):
            lp = path.parent / name
            if not lp.is_file():
                continue
            out.append(lp)
            out += [lp.parent / t for t in _parse_mtl_file(lp).values() if t and (lp.parent / t).is_file()]
    return out


def _open_image(path: Path):
    from PIL import Image

    img = Image.open(path)
    img.load()
    if img.mode not in ("RGB", "RGBA"):
        img = img.convert("RGBA" if ("transparency" in img.info or "A" in img.mode) else "RGB")
    return img


def _load_obj(path: Path) -> trimesh.Trimesh:
    raw = _read_obj(path)
    warnings: list[str] = []
    notes: list[str] = []
    base = path.parent

    # materials -> texture file
    mat_tex: dict[str, str | None] = {}
    libs_found = False
    libs: list[str] = []
    for lib in raw.mtllibs:  # "mtllib a.mtl b.mtl" names several files
        libs += [lib] if (base / lib).is_file() or len(lib.split()) == 1 else lib.split()
    for lib in libs:
        lp = base / lib
        if not lp.is_file():
            warnings.append(f"material library '{lib}' referenced by {path.name} not found; "
                            "loading untextured")
            continue
        libs_found = True
        mat_tex.update(_parse_mtl_file(lp))
    used = sorted(set(raw.tri_mtl.tolist()))
    used_names = [raw.mtl_names[i] for i in used if i >= 0]
    images: dict[str, Any] = {}
    for name in used_names:
        if name not in mat_tex:
            if libs_found:
                warnings.append(f"material '{name}' is not defined in the material library")
            continue
        tex = mat_tex[name]
        if tex is None:
            continue
        tp = base / tex
        if not tp.is_file():
            warnings.append(f"texture image '{tex}' of material '{name}' not found; loading untextured")
            continue
        try:
            images[name] = _open_image(tp)
        except Exception as exc:  # corrupt image: geometry is still fine
            warnings.append(f"texture image '{tex}' could not be read ({exc}); loading untextured")

    has_uv = raw.vt is not None and len(raw.tri_t) > 0 and bool((raw.tri_t >= 0).all())
    textured = False
    if images:
        tex_idx = [raw.mtl_names.index(n) for n in images]
        all_one = len(images) == 1 and bool((raw.tri_mtl == tex_idx[0]).all())
        if all_one and has_uv:
            textured = True
        elif len(images) > 1:
            warnings.append(f"{len(images)} textured materials ({', '.join(sorted(images))}): "
                            "texture dropped, geometry kept")
        elif not all_one:
            warnings.append("only part of the faces use the textured material: texture dropped, "
                            "geometry kept")
        else:
            warnings.append("textured material but faces without UVs: texture dropped")
    elif raw.vt is not None:
        notes.append("the file has UVs but no usable texture image: UVs ignored")

    V, F = raw.v, raw.tri_v
    uv = None
    if textured:
        # per-vertex UVs: one vertex per distinct (v, vt) pair (split at seams)
        nt = len(raw.vt)
        keys = (F * nt + raw.tri_t).ravel()
        ukeys, inv = np.unique(keys, return_inverse=True)
        vid, tid = ukeys // nt, ukeys % nt
        unused = np.setdiff1d(np.arange(len(V)), vid)  # keep unreferenced ones: cleanup counts them
        V = np.concatenate([V[vid], V[unused]])
        uv = np.concatenate([raw.vt[tid], np.zeros((len(unused), 2))])
        F = inv.reshape(-1, 3).astype(np.int64)

    stats = topology_stats(len(raw.v), raw.tri_v)
    stats["polygons"] = raw.n_polygons
    stats["duplicate_positions"] = int(len(raw.v) - len(np.unique(raw.v, axis=0)))
    if raw.n_short_faces:
        warnings.append(f"dropped {raw.n_short_faces} face lines with fewer than 3 vertices")
    if raw.n_polygons != len(raw.tri_v):
        notes.append(f"triangulated {raw.n_polygons} polygons into {len(raw.tri_v)} triangles")

    if textured:
        visual = trimesh.visual.TextureVisuals(uv=uv, image=next(iter(images.values())))
        mesh = trimesh.Trimesh(vertices=V, faces=F, visual=visual, process=False, validate=False)
    else:
        mesh = trimesh.Trimesh(vertices=V, faces=F, process=False, validate=False)
    mesh.metadata[META_KEY] = {"format": "obj", "stats": stats, "warnings": warnings, "notes": notes,
                               "textured": textured}
    return mesh


# ----------------------------------------------------------------------------------------------
# other formats (trimesh)
# ----------------------------------------------------------------------------------------------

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
        raise UserError(f"mesh file is empty: {path}")
    try:
        loaded = trimesh.load(str(path), process=False)
    except Exception as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UserError(f"could not read mesh file {path}: {msg}") from None
    if isinstance(loaded, trimesh.Scene):
        parts = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        if len(loaded.geometry) > 1:
            notes.append(f"concatenated {len(parts)} mesh parts of the scene")
    elif isinstance(loaded, trimesh.Trimesh):
        parts = [loaded] if len(loaded.faces) else []
    else:
        parts = []
    if isinstance(loaded, trimesh.Scene) and not loaded.geometry:
        raise UserError(f"could not read any mesh data from {path} (unreadable, or not a "
                        f"{path.suffix.lower()} file)")
    if not parts:
        kind = type(loaded).__name__
        verts = None if isinstance(loaded, trimesh.Scene) else getattr(loaded, "vertices", None)
        n = 0 if verts is None else len(verts)
        raise UserError(f"mesh has no faces ({kind}{f' with {n} vertices' if n else ''}; "
                        f"a point cloud or an unreadable file?): {path}")

    vs, fs, uvs, imgs = [], [], [], []
    off = 0
    for p in parts:
        v = np.asarray(p.vertices, dtype=np.float64)
        f = np.asarray(p.faces, dtype=np.int64)
        if f.ndim != 2 or f.shape[1] != 3:
            raise UserError(f"faces are not triangles ({f.shape}) in {path}")
        if ((f < 0) | (f >= len(v))).any():
            bad = int(((f < 0) | (f >= len(v))).any(axis=1).sum())
            raise UserError(f"{bad} faces reference vertices outside 0..{len(v) - 1} in {path}")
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
        raise UserError(f"vertex {i} has a non-finite coordinate {V[i].tolist()} in {path}")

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
        raise UserError(f"mesh has zero extent (all vertices at one point) in {path}")
    area2 = np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    if not (area2 > 1e-12 * diag * diag).any():
        raise UserError(f"all {len(F)} faces have zero area (vertices coincident or collinear) in {path}")


def load_mesh(path) -> trimesh.Trimesh:
    """Load and validate a mesh file; one clear :class:`UserError` line for bad input.

    Returns a ``trimesh.Trimesh`` built with ``process=False`` (nothing merged or dropped), with
    ``visual`` a ``TextureVisuals`` (per-vertex ``uv``, ``material.image``) when a texture image was
    found, and ``metadata[META_KEY]`` = {format, stats (as stored), warnings, notes, textured}.
    """
    path = Path(path).expanduser()
    if not path.exists():
        raise UserError(f"mesh file not found: {path}")
    if path.is_dir():
        raise UserError(f"mesh path is a directory, expected a mesh file: {path}")
    ext = path.suffix.lower()
    if ext not in SUPPORTED_EXTENSIONS:
        raise UserError(f"unsupported mesh format '{ext or path.name}' for {path}; "
                        f"use one of {', '.join(SUPPORTED_EXTENSIONS)}")
    try:
        mesh = _load_obj(path) if ext == ".obj" else _load_trimesh(path)
    except OSError as exc:
        raise UserError(f"could not read mesh file {path}: {exc.strerror or exc}") from None
    _check_geometry(mesh, path)
    mesh.metadata[META_KEY]["source"] = str(path.resolve())
    return mesh


# ----------------------------------------------------------------------------------------------
# repair
# ----------------------------------------------------------------------------------------------

def _repair(V: np.ndarray, F: np.ndarray, uv: np.ndarray | None, merge_tolerance: float,
            say: Callable[[str], None]) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, list[str]]:
    import pymeshlab as ml

    repairs: list[str] = []

    def record(msg: str) -> None:
        repairs.append(msg)
        say(msg)

    src0 = np.arange(len(V))
    if uv is not None:
        # weld only vertices equal in position AND uv; seams stay split
        key = np.concatenate([V, uv], axis=1)
        _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
        inv = inv.reshape(-1)
        n_merged = len(V) - len(first)
        if n_merged:
            record(f"merged {n_merged} duplicate vertices (same position and UV)")
        used = np.zeros(len(first), bool)
        used[inv[F]] = True
        n_seam = int(used.sum() - len(np.unique(V[first][used], axis=0)))
        if n_seam:
            record(f"textured: skipped welding by position and the tolerance merge, keeping "
                   f"{n_seam} UV-seam vertices split")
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
    if uv is None:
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
    src = np.rint(m.vertex_scalar_array()).astype(np.int64)
    uv2 = None
    if uv is not None:
        uv2 = uv[src0[src]]
    return V2, F2, uv2, repairs


def _decimate(V: np.ndarray, F: np.ndarray, uv: np.ndarray | None, target: int,
              say: Callable[[str], None]) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, str | None]:
    """Quadric edge collapse to ``target`` faces; returns (V, F, uv, warning)."""
    import pymeshlab as ml

    common = dict(targetfacenum=int(target), qualitythr=0.3, preserveboundary=True, boundaryweight=1.0,
                  preservenormal=True, optimalplacement=True, planarquadric=True)
    warning = None
    if uv is not None:
        try:
            ms = ml.MeshSet()
            ms.add_mesh(ml.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32),
                                v_tex_coords_matrix=np.ascontiguousarray(uv, dtype=np.float64)))
            ms.compute_texcoord_transfer_vertex_to_wedge()
            ms.meshing_decimation_quadric_edge_collapse_with_texture(extratcoordw=1.0, **common)
            ms.meshing_remove_unreferenced_vertices()
            m = ms.current_mesh()
            Vd = np.array(m.vertex_matrix(), dtype=np.float64)
            Fd = np.array(m.face_matrix(), dtype=np.int64)
            W = np.array(m.wedge_tex_coord_matrix(), dtype=np.float64).reshape(-1, 3, 2)
            rows = np.concatenate([Fd.reshape(-1, 1).astype(np.float64), W.reshape(-1, 2)], axis=1)
            urows, inv = np.unique(rows, axis=0, return_inverse=True)
            return Vd[urows[:, 0].astype(np.int64)], inv.reshape(-1, 3).astype(np.int64), urows[:, 1:], None
        except Exception as exc:  # fall back to geometry only
            warning = f"texture-aware decimation failed ({exc}); render mesh decimated untextured"
            say(warning)
    ms = ml.MeshSet()
    ms.add_mesh(ml.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    ms.meshing_decimation_quadric_edge_collapse(preservetopology=False, autoclean=True, **common)
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    return (np.array(m.vertex_matrix(), dtype=np.float64), np.array(m.face_matrix(), dtype=np.int64),
            None, warning)


def clean_mesh(path, *, decimate_above: int = 30000, decimate_target: int = 25000,
               merge_tolerance: float = 1e-6, log: Callable[[str], None] | None = None) -> CleanResult:
    """Load, validate, repair, normalise and (for rendering) decimate a mesh file.

    Args:
        path: mesh file (OBJ, PLY, OFF, STL, GLB, GLTF).
        decimate_above: faces above which a decimated render copy is made.
        decimate_target: face count of that copy.
        merge_tolerance: untextured meshes merge vertices closer than this fraction of the bbox
            diagonal (0 disables; exact duplicates are always welded).
        log: called with one human-readable line per step.

    Raises:
        UserError: bad input (see :func:`load_mesh`) or nothing left after cleanup.
    """
    t0 = time.perf_counter()
    path = Path(path).expanduser()

    def say(msg: str) -> None:
        logger.info("%s: %s", path.name, msg)
        if log is not None:
            log(msg)

    mesh = load_mesh(path)
    info = mesh.metadata[META_KEY]
    t_load = time.perf_counter() - t0
    warnings = list(info["warnings"])
    for w in warnings:
        say(f"warning: {w}")
    for n in info["notes"]:
        say(n)
    V = np.asarray(mesh.vertices, dtype=np.float64)
    F = np.asarray(mesh.faces, dtype=np.int64)
    uv = texture = None
    if info["textured"]:
        uv = np.asarray(mesh.visual.uv, dtype=np.float64)
        texture = mesh.visual.material.image
    before = dict(info["stats"])
    say(f"loaded {before['vertices']} vertices, {before['faces']} faces"
        + (f", texture {texture.size[0]}x{texture.size[1]}" if texture is not None else ""))

    t1 = time.perf_counter()
    V, F, uv, repairs = _repair(V, F, uv, merge_tolerance, say)
    if len(F) == 0:
        raise UserError(f"no faces left after cleanup (all degenerate or duplicated) in {path}")
    t_repair = time.perf_counter() - t1

    center, scale = normalization(V)
    Vn = (V - center) / scale
    after = topology_stats(len(Vn), F)

    t2 = time.perf_counter()
    rV, rF, ruv = Vn, F, uv
    decimated = False
    if decimate_above is not None and len(F) > decimate_above:
        rV, rF, ruv, w = _decimate(Vn, F, uv, decimate_target, say)
        if w:
            warnings.append(w)
        decimated = True
        say(f"render mesh decimated {len(F)} -> {len(rF)} faces")
    t_dec = time.perf_counter() - t2

    meta: dict[str, Any] = {
        "source": info["source"],
        "format": info["format"],
        "counts_before": before,
        "counts_after": after,
        "repairs": repairs,
        "notes": list(info["notes"]),
        "normalization": {"center": [float(c) for c in center], "scale": float(scale)},
        "textured": texture is not None,
        "texture_size": list(texture.size) if texture is not None else None,
        "render_mesh": {"vertices": int(len(rV)), "faces": int(len(rF)), "decimated": decimated,
                        "textured": ruv is not None},
        "parameters": {"decimate_above": decimate_above, "decimate_target": decimate_target,
                       "merge_tolerance": merge_tolerance},
        "warnings": warnings,
    }
    if uv is not None:
        nw, fw = _welded_faces(Vn, F)
        meta["counts_after_welded_by_position"] = topology_stats(nw, fw)
    total = time.perf_counter() - t0
    meta["seconds"] = round(total, 3)
    meta["timings"] = {"load": round(t_load, 3), "repair": round(t_repair, 3),
                       "decimate": round(t_dec, 3)}
    say(f"cleaned: {after['vertices']} vertices, {after['faces']} faces, "
        f"{after['boundary_edges']} boundary edges, {after['non_manifold_edges']} non-manifold edges, "
        f"{after['components']} components in {total:.2f} s")
    return CleanResult(vertices=Vn, faces=F, uv=uv, texture=texture, center=np.asarray(center),
                       scale=float(scale), meta=meta, render_vertices=rV, render_faces=rF,
                       render_uv=ruv, warnings=warnings)


# ----------------------------------------------------------------------------------------------
# writing
# ----------------------------------------------------------------------------------------------

def _obj_text(V: np.ndarray, F: np.ndarray, uv: np.ndarray | None, mtl: str | None) -> str:
    import io

    buf = io.StringIO()
    buf.write("# WIR3D cleaned mesh, normalised frame (y-up, unit sphere)\n")
    if mtl:
        buf.write(f"mtllib {mtl}\nusemtl material0\n")
    np.savetxt(buf, V, fmt="v %.9g %.9g %.9g")
    if uv is not None:
        np.savetxt(buf, uv, fmt="vt %.9g %.9g")
        f1 = F + 1
        np.savetxt(buf, np.repeat(f1, 2, axis=1), fmt="f %d/%d %d/%d %d/%d")
    else:
        np.savetxt(buf, F + 1, fmt="f %d %d %d")
    return buf.getvalue()


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_clean_mesh(result: CleanResult, out_dir: Path) -> dict:
    """Write the stage outputs into ``out_dir`` (atomic per file).

    Files: ``mesh.npz`` (vertices, faces, uv if any, center, scale), ``mesh.obj`` (+ ``mesh.mtl``
    and ``texture.png`` when textured), ``render_mesh.npz`` (same keys; decimated copy or the same
    content) and ``mesh_meta.json``. Returns ``{key: Path}``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}

    def npz(name: str, V, F, uv) -> Path:
        arrays = {"vertices": np.asarray(V, np.float64), "faces": np.asarray(F, np.int64),
                  "center": np.asarray(result.center, np.float64), "scale": np.float64(result.scale)}
        if uv is not None:
            arrays["uv"] = np.asarray(uv, np.float64)
        p = out_dir / name
        with atomic_open(p, "wb") as fh:
            np.savez(fh, **arrays)
        return p

    paths["mesh_npz"] = npz("mesh.npz", result.vertices, result.faces, result.uv)
    rV = result.render_vertices if result.render_vertices is not None else result.vertices
    rF = result.render_faces if result.render_faces is not None else result.faces
    ruv = result.render_uv if result.render_vertices is not None else result.uv
    paths["render_mesh_npz"] = npz("render_mesh.npz", rV, rF, ruv)

    textured = result.uv is not None and result.texture is not None
    if textured:
        tex = out_dir / "texture.png"
        with atomic_open(tex, "wb") as fh:
            result.texture.save(fh, format="PNG")
        mtl = out_dir / "mesh.mtl"
        atomic_write_text(mtl, "newmtl material0\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd texture.png\n")
        paths["texture"], paths["mesh_mtl"] = tex, mtl
    obj = out_dir / "mesh.obj"
    text = _obj_text(result.vertices, result.faces, result.uv if textured else None,
                     "mesh.mtl" if textured else None)
    atomic_write_text(obj, text)
    paths["mesh_obj"] = obj

    meta = dict(result.meta)
    meta["files"] = {k: p.name for k, p in paths.items()}
    meta_path = out_dir / "mesh_meta.json"
    atomic_write_text(meta_path, json.dumps(_jsonable(meta), indent=2))
    paths["meta"] = meta_path
    return paths
