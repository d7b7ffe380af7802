"""The OBJ reader (our own: trimesh's drops unreferenced vertices, splits by normal index and crashes on
bad indices), the MTL chain (``mtllib`` / ``usemtl`` / ``map_Kd``) and the side files an OBJ refers to.

Polygons are fan-triangulated; ``vt`` indices are kept; the texture image is opened with PIL. A missing
MTL or texture file is a warning (the mesh loads untextured), never silent.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from ..errors import InputError
from .topology import topology_stats

__all__ = ["META_KEY", "obj_side_files", "load_obj"]

#: key under ``Trimesh.metadata`` where the loaders leave what they found
META_KEY = "wir3d_load"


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
        raise InputError(f"mesh file is empty: {path}")
    if b"\x00" in data:
        raise InputError(f"not a text OBJ file (binary data): {path}")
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
            raise InputError(f"malformed {what} on line {lineno} of {path}: {line.strip()[:60]!r} "
                            f"({exc})") from None

    if not v:
        if n_known == 0 and not vt:
            raise InputError(f"not a readable OBJ file (no OBJ statements found): {path}")
        raise InputError(f"mesh has no vertices: {path}")
    if not tri_v:
        raise InputError(f"mesh has no faces (only {len(v)} vertices: a point cloud or line set?): {path}")

    V = np.asarray(v, dtype=np.float64)
    Fv = np.asarray(tri_v, dtype=np.int64)
    Ft = np.asarray(tri_t, dtype=np.int64)
    lines = np.asarray(face_line)
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"vertex {i + 1} has a non-finite coordinate {V[i].tolist()} "
                        f"({int(bad.sum())} such vertex/vertices) in {path}")
    bad_f = ((Fv < 0) | (Fv >= len(V))).any(axis=1)
    if bad_f.any():
        i = int(np.flatnonzero(bad_f)[0])
        raise InputError(f"face on line {lines[i]} references a vertex outside 1..{len(V)} "
                        f"({int(bad_f.sum())} bad face(s)) in {path}")
    has_t = (Ft >= 0).all(axis=1)
    bad_t = has_t & ((Ft >= len(vt)) | (Ft < 0)).any(axis=1) if len(Ft) else np.zeros(0, bool)
    if bad_t.any():
        i = int(np.flatnonzero(bad_t)[0])
        raise InputError(f"face on line {lines[i]} references a texture coordinate outside "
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


def load_obj(path: Path) -> trimesh.Trimesh:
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


