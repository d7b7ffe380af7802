"""The OBJ reader (our own: trimesh's drops unreferenced vertices, splits by normal index and crashes on
bad indices), the MTL chain (``mtllib`` / ``usemtl`` / ``Kd`` / ``map_Kd``) and the side files an OBJ refers to.

Polygons are fan-triangulated; ``vt`` indices are kept; ``v x y z r g b`` colours are read; texture images
are opened with PIL (paths written Windows-style or in another case are found). One image on every face
stays as it is; several materials become an atlas (``pipeline.mesh.appearance``). A missing MTL or texture
file is a warning (that material falls back to its Kd colour or grey), never silent.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from ..errors import InputError
from .appearance import META_KEY, Material, build_appearance, none_info, with_appearance
from .obj_plain import duplicate_rows, read_plain_obj as _read_plain_obj
from .topology import topology_stats

__all__ = ["META_KEY", "obj_side_files", "load_obj", "resolve_texture"]


_OBJ_KNOWN = {"vn", "vp", "o", "g", "s", "l", "p", "cstype", "deg", "bmat", "step", "curv", "curv2",
              "surf", "parm", "trim", "hole", "scrv", "sp", "end", "con", "mg", "lod", "usemap",
              "maplib", "shadow_obj", "trace_obj", "ctech", "stech", "bevel", "c_interp", "d_interp"}


@dataclass
class _RawObj:
    v: np.ndarray               # (Nv, 3)
    v_color: np.ndarray | None  # (Nv, 3) 'v x y z r g b' colours in [0, 1] (white where a line has none)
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
    plain = _read_plain_obj(data)
    if plain is not None:
        return _checked(path, plain[0], None, [], plain[1], np.full_like(plain[1], -1), np.full(len(plain[1]), -1),
                        plain[2], [], [], len(plain[1]), 0)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")
    text = text.replace("\\\r\n", " ").replace("\\\n", " ")

    v: list[tuple[float, float, float]] = []
    v_col: dict[int, tuple[float, float, float]] = {}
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
                if len(parts) >= 7:  # 'v x y z r g b' ('v x y z w' has a weight, no colour)
                    v_col[len(v)] = (float(parts[4]), float(parts[5]), float(parts[6]))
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
    return _checked(path, np.asarray(v, dtype=np.float64), v_col, vt, np.asarray(tri_v, dtype=np.int64),
                    np.asarray(tri_t, dtype=np.int64), np.asarray(tri_mtl, dtype=np.int64), face_line, mtl_names,
                    mtllibs, n_poly, n_short)


def _checked(path: Path, V: np.ndarray, v_col: dict | None, vt: list, Fv: np.ndarray, Ft: np.ndarray,
             tri_mtl: np.ndarray, face_line: list[int], mtl_names: list[str], mtllibs: list[str], n_poly: int,
             n_short: int) -> _RawObj:
    """The checks of the parsed arrays (finite coordinates, indices in range) and the _RawObj."""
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
    v_color = None
    if v_col:
        given = np.asarray(list(v_col.values()), np.float64)
        if np.nanmax(given) > 1.0:  # written as 0..255
            given = given / 255.0
        v_color = np.ones((len(V), 3))
        v_color[np.fromiter(v_col.keys(), np.int64)] = np.clip(np.nan_to_num(given, nan=1.0), 0.0, 1.0)
    return _RawObj(v=V, v_color=v_color, vt=np.asarray(vt, dtype=np.float64).reshape(-1, 2) if vt else None,
                   tri_v=Fv, tri_t=Ft, tri_mtl=tri_mtl,
                   mtl_names=mtl_names, mtllibs=mtllibs, n_polygons=n_poly, n_short_faces=n_short)


#: MTL map options and how many arguments each takes (-o / -s / -t take 1 to 3 numbers)
_MAP_OPTIONS = {"-blendu": 1, "-blendv": 1, "-bm": 1, "-boost": 1, "-cc": 1, "-clamp": 1, "-imfchan": 1,
                "-mm": 2, "-texres": 1, "-type": 1, "-o": 3, "-s": 3, "-t": 3}


def _map_file(rest: str) -> str:
    """The file name of an MTL ``map_Kd`` statement, its options (``-s 1 1 1``, ``-bm 0.5``) skipped."""
    toks = rest.split()
    i = 0
    while i < len(toks) and toks[i].lower() in _MAP_OPTIONS:
        n = _MAP_OPTIONS[toks[i].lower()]
        i += 1
        for _ in range(n):
            if i < len(toks) - 1 and (n != 3 or _is_number(toks[i])):
                i += 1
    return " ".join(toks[i:]) if i < len(toks) else rest.strip()


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return True


def _case_insensitive(base: Path, rel: str) -> Path | None:
    p = base
    for part in [q for q in rel.split("/") if q and q != "."]:
        if part == "..":
            p = p.parent
            continue
        if (p / part).exists():
            p = p / part
            continue
        try:
            hit = [c for c in p.iterdir() if c.name.lower() == part.lower()]
        except OSError:
            return None
        if not hit:
            return None
        p = hit[0]
    return p if p.is_file() else None


def resolve_texture(base: Path, ref: str) -> Path | None:
    """The image an MTL map names, relative to the MTL's folder ``base``: as written; with Windows separators
    (``.\\tex.jpg``, ``textures\\\\a.png``, ``C:\\models\\a.png``) read as folders; case-insensitively; by
    its file name alone beside the MTL. None if no such file."""
    ref = ref.strip().strip('"')
    if not ref:
        return None
    if (base / ref).is_file():
        return base / ref
    norm = re.sub(r"[\\/]+", "/", ref)
    if re.match(r"^[A-Za-z]:/", norm):
        norm = norm[3:]
    for cand in (norm, norm.lstrip("/")):
        hit = (base / cand) if (base / cand).is_file() else _case_insensitive(base, cand)
        if hit is not None:
            return hit
    name = norm.rsplit("/", 1)[-1]
    return (base / name) if (base / name).is_file() else _case_insensitive(base, name)


@dataclass
class _MtlEntry:
    kd: tuple[float, float, float] | None = None
    map_kd: str | None = None     # the file name as written


def _parse_mtl_file(mtl_path: Path) -> dict[str, _MtlEntry]:
    """material name -> its Kd colour and the texture file its map_Kd names (None where absent)."""
    mats: dict[str, _MtlEntry] = {}
    cur = None
    for line in mtl_path.read_text(errors="replace").splitlines():
        parts = line.split()
        if not parts:
            continue
        k = parts[0].lower()
        if k == "newmtl":
            cur = mats.setdefault(line.strip()[6:].strip(), _MtlEntry())
        elif cur is None:
            continue
        elif k == "map_kd":
            rest = line.strip()[6:].strip()
            cur.map_kd = rest if resolve_texture(mtl_path.parent, rest) is not None else _map_file(rest)
        elif k == "kd" and len(parts) >= 2 and parts[1].lower() != "spectral":
            try:
                vals = [float(x) for x in parts[1:4]]
            except ValueError:
                continue
            vals = (vals * 3)[:3] if len(vals) == 1 else vals
            if len(vals) == 3 and all(np.isfinite(vals)):
                cur.kd = tuple(float(min(max(x, 0.0), 1.0)) for x in vals)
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
            for e in _parse_mtl_file(lp).values():
                tp = resolve_texture(lp.parent, e.map_kd) if e.map_kd else None
                if tp is not None:
                    out.append(tp)
    return out


def _open_image(path: Path):
    from PIL import Image

    img = Image.open(path)
    img.load()
    if img.mode not in ("RGB", "RGBA"):
        img = img.convert("RGBA" if ("transparency" in img.info or "A" in img.mode) else "RGB")
    return img


def _materials(raw: _RawObj, path: Path, warnings: list[str]) -> list[Material]:
    """The OBJ's materials (index = ``raw.tri_mtl``) with their Kd colours and opened images."""
    base = path.parent
    defs: dict[str, tuple[Path, _MtlEntry]] = {}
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
        defs.update({k: (lp.parent, e) for k, e in _parse_mtl_file(lp).items()})
    used = set(raw.tri_mtl.tolist())
    out = []
    for i, name in enumerate(raw.mtl_names):
        if name not in defs:
            if libs_found and i in used:
                warnings.append(f"material '{name}' is not defined in the material library")
            out.append(Material(name))
            continue
        mdir, e = defs[name]
        img, file = None, e.map_kd
        if e.map_kd and i in used:
            fallback = "its Kd colour" if e.kd is not None else "grey"
            tp = resolve_texture(mdir, e.map_kd)
            if tp is None:
                warnings.append(f"texture image '{e.map_kd}' of material '{name}' not found; "
                                f"the material uses {fallback}")
            else:
                try:
                    img, file = _open_image(tp), str(tp.relative_to(base)) if tp.is_relative_to(base) else tp.name
                except Exception as exc:  # corrupt image: geometry is still fine
                    warnings.append(f"texture image '{e.map_kd}' could not be read ({exc}); "
                                    f"the material uses {fallback}")
        out.append(Material(name, image=img, color=e.kd, image_file=file, multiply=False))
    return out


def load_obj(path: Path) -> trimesh.Trimesh:
    raw = _read_obj(path)
    warnings: list[str] = []
    notes: list[str] = []
    mats = _materials(raw, path, warnings)
    with_image = [i for i, m in enumerate(mats) if m.image is not None and (raw.tri_mtl == i).any()]
    with_color = [i for i, m in enumerate(mats) if m.color is not None and (raw.tri_mtl == i).any()]
    has_uv = raw.vt is not None and len(raw.tri_t) > 0 and bool((raw.tri_t >= 0).all())
    # one image on every face, with UVs, nothing else: the texture as it always was (byte for byte)
    single = (len(with_image) == 1 and bool((raw.tri_mtl == with_image[0]).all()) and has_uv
              and raw.v_color is None)
    plain = not with_image and not with_color and raw.v_color is None

    V, F = raw.v, raw.tri_v
    uv = image = colors = None
    if single:
        # per-vertex UVs: one vertex per distinct (v, vt) pair (split at seams)
        nt = len(raw.vt)
        keys = (F * nt + raw.tri_t).ravel()
        ukeys, inv = np.unique(keys, return_inverse=True)
        vid, tid = ukeys // nt, ukeys % nt
        unused = np.setdiff1d(np.arange(len(V)), vid)  # keep unreferenced ones: cleanup counts them
        V = np.concatenate([V[vid], V[unused]])
        uv = np.concatenate([raw.vt[tid], np.zeros((len(unused), 2))])
        F = inv.reshape(-1, 3).astype(np.int64)
        image = mats[with_image[0]].image
        appearance = {"kind": "texture", "materials": [
            {"name": mats[with_image[0]].name, "color": list(mats[with_image[0]].color or []) or None,
             "image": mats[with_image[0]].image_file, "image_size": list(image.size), "faces": len(F),
             "uses": "image"}], "atlas_size": None, "texture_size": list(image.size), "vertex_colors": False}
    elif plain:
        if raw.vt is not None:
            notes.append("the file has UVs but no usable texture image: UVs ignored")
        appearance = none_info()
    else:
        corner_uv = None
        if raw.vt is not None and len(raw.tri_t):
            t = np.where(raw.tri_t >= 0, raw.tri_t, 0)
            corner_uv = np.where((raw.tri_t >= 0)[..., None], raw.vt[t], np.nan)
        V, F, app = build_appearance(V, F, raw.tri_mtl, mats, corner_uv=corner_uv,
                                     vertex_colors=raw.v_color)
        uv, image, colors, appearance = app.uv, app.image, app.colors, app.info
        notes += appearance.pop("notes", [])
        for m in appearance["materials"]:
            if m["uses"] == "image+color":
                notes.append(f"material '{m['name']}': faces without UVs use its colour")

    stats = topology_stats(len(raw.v), raw.tri_v)
    stats["polygons"] = raw.n_polygons
    stats["duplicate_positions"] = duplicate_rows(raw.v)
    if raw.n_short_faces:
        warnings.append(f"dropped {raw.n_short_faces} face lines with fewer than 3 vertices")
    if raw.n_polygons != len(raw.tri_v):
        notes.append(f"triangulated {raw.n_polygons} polygons into {len(raw.tri_v)} triangles")
    return with_appearance(V, F, uv, image, colors, {
        "format": "obj", "stats": stats, "warnings": warnings, "notes": notes, "appearance": appearance})
