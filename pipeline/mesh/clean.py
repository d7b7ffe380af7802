"""The CleanMesh work: load, validate, repair (pymeshlab), normalise, decimate a render copy (and, for scans, a work
copy), write.

``clean_mesh(path)`` is the whole stage (the luigi task ``CleanMesh`` calls it and :func:`write_clean_mesh`).

Loading
    * OBJ files are read by our own small parser (``pipeline.mesh.obj``): trimesh's OBJ loader silently drops
      unreferenced vertices, splits vertices by normal index and crashes or drops faces on bad indices. Polygons
      are fan-triangulated, ``vt`` indices kept, the ``mtllib``/``usemtl``/``Kd``/``map_Kd`` chain resolved by hand.
    * Appearance (``pipeline.mesh.appearance``): one texture image covering every face is kept as it is;
      several images or colour-only materials become one atlas (``texture.png``) with UVs remapped into
      their tiles; per-vertex colours (``colors``, multiplied with the texture) come from PLY / OBJ / glTF
      vertex or face colours. ``mesh_meta.json``'s ``appearance`` records what was found.
    * PLY / OFF / STL / GLB / GLTF go through ``trimesh.load(process=False)``; a Scene is baked and concatenated;
      textures come from ``material.baseColorTexture`` (glTF) or ``material.image``.
    * Every format is validated on the raw arrays: faces exist, indices in range, coordinates finite, non-zero
      extent, not every face degenerate. Problems raise :class:`InputError`.

Repair (pymeshlab, counts before/after logged)
    remove unreferenced vertices -> weld duplicate vertices -> merge vertices closer than ``merge_tolerance`` x
    bbox diagonal -> remove zero-area and duplicate faces (also the opposite-winding copies of double-sided
    meshes) -> repair non-manifold edges and vertices, repeated until clean -> remove unreferenced vertices.

    Textured and coloured meshes carry per-vertex UVs and colours (vertices split at seams). Welding by position would
    merge the two sides of a seam and lose UVs, so for them welding is done in numpy on the pair (position, UV) and
    the tolerance merge is skipped. The original vertex index rides through pymeshlab in the per-vertex quality,
    so UVs are looked up exactly afterwards, also for the vertices split at non-manifold vertices.

Frame
    The loaded vertices are first rotated by ``R`` = :func:`pipeline.geometry.frame.up_rotation` of ``up``
    (the file's up axis to +Y; not applied for ``up = "y"``), then levelled where a large ground plane is
    tilted (:mod:`pipeline.mesh.ground`, ``ground_share``), before the repair, so a rotated file is cleaned
    exactly as its y-up copy. The result is in the normalised frame (bbox centre, largest vertex norm 1) of the
    rotated vertices: ``original = R.T @ (normalised * scale + center)`` (:class:`pipeline.geometry.frame.Frame`).

Floaters and holes (:mod:`pipeline.mesh.pieces`)
    Loose pieces under ``floater_size`` of the bbox diagonal are removed (``floaters``); holes are reported.

Hidden interiors (``remove_interior``)
    Faces that no viewpoint outside the mesh sees (seats inside a CAD car, the buried ends of interpenetrating
    parts) are removed, with the vertices no face uses any more (UVs follow), before the render copy is made:
    the Freestyle targets would draw them. Ray casts ignore normals, so thin parts, sheets and open shapes
    whose inside shows (a cup, a vase) keep every face (:mod:`pipeline.mesh.interior`). One closed component
    (a scan, a sculpture) has no inside to hide and skips the ray casts.

Decimation
    Meshes with more than ``decimate_above`` faces get a decimated copy (quadric edge collapse to ``decimate_target``
    faces, texture-aware on wedge UVs) for rendering only; the full cleaned mesh stays the geometric reference.

Work copy (scans)
    Meshes with more than ``work_faces`` faces (default 300k, above every shared mesh) also get a work copy of
    ``work_target`` faces (:func:`pipeline.mesh.repair.work_copy`: vertex clustering, then quadric collapse),
    written as ``work_mesh.npz``; keypoint detection and the mesh contours work on it
    (:func:`pipeline.stages.clean.load_work_mesh`, keypoints mapped back to the nearest full-mesh vertex), and
    the render copy is decimated from it. The repair, the interior removal, the optimisation's distances and the
    metrics' surface sampling keep the full mesh. At or below ``work_faces`` nothing is made.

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

from ..errors import InputError, warn
from ..geometry.cameras import normalization
from ..geometry.frame import Frame, up_rotation
from ..io.atomic import atomic_open, atomic_write_text
from .interior import MIN_AREA_FRACTION, find_hidden_faces
from .ground import ground_rotation
from .load import META_KEY, load_mesh
from .pieces import drop_faces, find_floaters, hole_report
from .repair import decimate, repair, work_copy
from .topology import topology_stats, welded_faces

if TYPE_CHECKING:  # pragma: no cover
    import PIL.Image

__all__ = ["CleanResult", "clean_mesh", "write_clean_mesh"]

logger = logging.getLogger(__name__)


@dataclass
class CleanResult:
    """Output of :func:`clean_mesh` (all geometry in the normalised frame)."""

    vertices: np.ndarray      # (V, 3) float64
    faces: np.ndarray         # (F, 3) int64
    uv: np.ndarray | None     # (V, 2) per-vertex UVs (split at seams) or None
    texture: "PIL.Image.Image | None"   # the texture image or atlas (pipeline.mesh.appearance)
    center: np.ndarray        # (3,) bbox centre of the rotated vertices
    scale: float              # original = R.T @ (normalised * scale + center)
    meta: dict                # what goes into mesh_meta.json
    rotation: np.ndarray | None = None  # (3, 3) R, file axes -> y-up; None = identity (up = "y")
    # render copy (decimated when faces > decimate_above, else the same arrays)
    render_vertices: np.ndarray | None = None
    render_faces: np.ndarray | None = None
    render_uv: np.ndarray | None = None
    warnings: list[str] = field(default_factory=list)
    colors: np.ndarray | None = None          # (V, 3) per-vertex colours in [0, 1] (sRGB) or None
    render_colors: np.ndarray | None = None   # the render copy's (rV, 3) colours or None
    # work copy (only when faces > work_faces): (wV, 3), (wF, 3), (wV, 2) | None, (wV, 3) | None
    work_vertices: np.ndarray | None = None
    work_triangles: np.ndarray | None = None
    work_uv: np.ndarray | None = None
    work_colors: np.ndarray | None = None
    # (M, 2) vertex pairs of the edges the interior removal opened (kept faces that met removed ones) or None
    cut_edges: np.ndarray | None = None
    render_cut_edges: np.ndarray | None = None   # the same edges on the render copy (None where it is decimated)

    @property
    def textured(self) -> bool:
        return self.uv is not None and self.texture is not None

    @property
    def frame(self) -> Frame:
        """The map between the file's coordinates and the normalised frame."""
        return Frame(self.center, self.scale, self.rotation)

    def to_original(self, points: np.ndarray) -> np.ndarray:
        """Normalised-frame points -> original mesh coordinates."""
        return self.frame.to_original(points)


def clean_mesh(path, *, decimate_above: int = 30000, decimate_target: int = 25000,
               merge_tolerance: float = 1e-6, up: str = "y", remove_interior: bool = True,
               work_faces: int | None = 300000, work_target: int = 25000, floater_size: float = 0.01,
               ground_share: float = 0.25, log: Callable[[str], None] | None = None) -> CleanResult:
    """Load, validate, repair, normalise and (for rendering) decimate a mesh file.

    Args:
        path: mesh file (OBJ, PLY, OFF, STL, GLB, GLTF).
        decimate_above: faces above which a decimated render copy is made.
        decimate_target: face count of that copy.
        merge_tolerance: untextured meshes merge vertices closer than this fraction of the bbox
            diagonal (0 disables; exact duplicates are always welded).
        up: the file's up axis (``x y z -x -y -z``), rotated to +Y before everything else.
        remove_interior: remove the faces no outside viewpoint sees (and the vertices left unused).
        work_faces: faces above which a decimated work copy of ``work_target`` faces is made (None: never).
        work_target: face count of that copy.
        floater_size: loose pieces smaller than this share of the bounding-box diagonal are removed
            (:func:`pipeline.mesh.pieces.find_floaters`; 0 keeps them).
        ground_share: a tilted plane holding this share of the surface is levelled (:mod:`.ground`; 0: never).
        log: called with one human-readable line per step.

    Raises:
        InputError: bad input (see :func:`load_mesh`) or nothing left after cleanup.
    """
    t0 = time.perf_counter()
    path = Path(path).expanduser()

    def say(msg: str) -> None:
        logger.info("%s: %s", path.name, msg)
        if log is not None:
            log(msg)

    rotation = up_rotation(up)
    mesh = load_mesh(path)
    info = mesh.metadata[META_KEY]
    t_load = time.perf_counter() - t0
    warnings = list(info["warnings"])
    for w in warnings:
        warn(w)
    for n in info["notes"]:
        say(n)
    V = np.asarray(mesh.vertices, dtype=np.float64)
    if rotation is not None:  # a signed permutation of the axes: exact
        V = V @ rotation.T
        say(f"up axis {up}: rotated to +y")
    F = np.asarray(mesh.faces, dtype=np.int64)
    level, ground = ground_rotation(V, F, ground_share)
    if level is not None:
        V, rotation = V @ level.T, level if rotation is None else level @ rotation
        msg = (f"{path.name}: its ground plane ({100 * ground['share']:.0f} % of the surface) was tilted "
               f"{ground['tilt_deg']:.1f}° from the up axis: levelled (mesh.ground_share = {ground_share:g})")
        warnings.append(msg)
        warn(msg)
    uv = texture = None
    if info["textured"]:
        uv = np.asarray(mesh.visual.uv, dtype=np.float64)
        texture = mesh.visual.material.image
    colors = info.get("colors")
    colors = None if colors is None else np.asarray(colors, dtype=np.float64)
    before = dict(info["stats"])
    say(f"loaded {before['vertices']} vertices, {before['faces']} faces"
        + (f", texture {texture.size[0]}x{texture.size[1]}" if texture is not None else ""))

    t1 = time.perf_counter()
    V, F, uv, colors, repairs = repair(V, F, uv, merge_tolerance, say, colors=colors)
    if len(F) == 0:
        raise InputError(f"no faces left after cleanup (all degenerate or duplicated) in {path}")
    drop, floaters = find_floaters(V, F, floater_size)
    if floaters["removed"]:
        V, F, uv, colors, _ = drop_faces(V, F, drop, uv, colors)
        msg = (f"{path.name}: removed {floaters['removed']} floaters (loose pieces under {100 * floater_size:g} % of "
               f"the bounding-box diagonal, {floaters['faces']} faces; mesh.floater_size = {floater_size:g})")
        say(msg.split(": ", 1)[1])
        warn(msg)
        warnings.append(msg)
    holes = hole_report(V, F)  # of the mesh as repaired (not the borders the interior removal opens)
    t_repair = time.perf_counter() - t1

    t3 = time.perf_counter()
    interior = cut = None
    topo = topology_stats(len(V), F)
    if remove_interior and _one_closed_surface(topo if uv is None and colors is None
                                               else topology_stats(*welded_faces(V, F))):  # seams split vertices
        interior = {"faces_removed": 0, "area_fraction": 0.0, "seconds": 0.0,
                    "skipped": "one closed component: nothing lies inside it"}
    elif remove_interior:
        V, F, uv, colors, interior, cut = _remove_hidden(V, F, uv, colors)
        if interior["faces_removed"]:
            say(f"removed {interior['faces_removed']} hidden interior faces "
                f"({100 * interior['area_fraction']:.1f} % of the area) in {interior['seconds']:.2f} s")
            msg = (f"{path.name}: removed {interior['faces_removed']} interior faces that no outside viewpoint "
                   f"sees ({100 * interior['area_fraction']:.1f} % of the surface area; mesh.remove_interior = "
                   f"true); renders, optimisation and metrics use the mesh without them")
            warn(msg)
            warnings.append(msg)
    t_interior = time.perf_counter() - t3
    center, scale = normalization(V)
    Vn = (V - center) / scale
    after = topo if not (interior or {}).get("faces_removed") else topology_stats(len(Vn), F)

    t4 = time.perf_counter()
    work = None  # (wV, wF, wuv, wcol) above work_faces
    if work_faces is not None and len(F) > work_faces:
        *work, w = work_copy(Vn, F, uv, work_target, say, colors=colors)
        if w:
            warnings.append(w)
        say(f"work copy: {len(work[1])} faces")
        msg = (f"{path.name} has {len(F)} faces: keypoints and mesh contours use a decimated work copy of "
               f"{len(work[1])} faces (mesh.work_faces = {work_faces}); distances and metrics use the full mesh")
        warn(msg)
        warnings.append(msg)
    t_work = time.perf_counter() - t4

    t2 = time.perf_counter()
    rV, rF, ruv, rcol, rcut = Vn, F, uv, colors, cut
    decimated = False
    if decimate_above is not None and len(F) > decimate_above:
        src = (Vn, F, uv, colors) if work is None else work  # scans: from the work copy (much faster)
        if len(src[1]) > decimate_target:
            rV, rF, ruv, rcol, w = decimate(src[0], src[1], src[2], decimate_target, say, colors=src[3])
            if w:
                warnings.append(w)
        else:
            rV, rF, ruv, rcol = src
        decimated = True
        rcut = None  # a decimated copy has other vertices: its drawings keep the opened edges (see pieces.py)
        warn(f"{path.name} has {len(F)} faces: Blender renders use a decimated copy of {len(rF)} faces "
             f"(mesh.decimate_above = {decimate_above}); the optimisation and metrics use the full mesh")
    t_dec = time.perf_counter() - t2

    meta: dict[str, Any] = {
        "source": info["source"],
        "format": info["format"],
        "counts_before": before,
        "counts_after": after,
        "repairs": repairs,
        "notes": list(info["notes"]),
        "normalization": Frame(center, scale, rotation).as_dict(),
        "up": up,
        "rotation": (np.eye(3) if rotation is None else rotation).tolist(),
        "textured": texture is not None,
        "texture_size": list(texture.size) if texture is not None else None,
        "render_mesh": {"vertices": int(len(rV)), "faces": int(len(rF)), "decimated": decimated,
                        "textured": ruv is not None, **({"colors": True} if rcol is not None else {})},
        "interior": interior,
        "floaters": floaters,
        "ground": ground,
        "holes": holes,
        "parameters": {"decimate_above": decimate_above, "decimate_target": decimate_target,
                       **({} if work is None else {"work_faces": work_faces, "work_target": work_target}),
                       "merge_tolerance": merge_tolerance, "up": up, "remove_interior": remove_interior,
                       "floater_size": floater_size, "ground_share": ground_share},
        "warnings": warnings,
    }
    if work is not None:
        meta["work_mesh"] = {"vertices": int(len(work[0])), "faces": int(len(work[1])),
                             "textured": work[2] is not None, **({"colors": True} if work[3] is not None else {})}
    meta["appearance"] = info.get("appearance")
    if uv is not None or colors is not None:
        nw, fw = welded_faces(Vn, F)
        meta["counts_after_welded_by_position"] = topology_stats(nw, fw)
    total = time.perf_counter() - t0
    meta["seconds"] = round(total, 3)
    meta["timings"] = {"load": round(t_load, 3), "repair": round(t_repair, 3),
                       "interior": round(t_interior, 3), "decimate": round(t_dec, 3),
                       **({} if work is None else {"work_copy": round(t_work, 3)})}
    say(f"cleaned: {after['vertices']} vertices, {after['faces']} faces, "
        f"{after['boundary_edges']} boundary edges, {after['non_manifold_edges']} non-manifold edges, "
        f"{after['components']} components in {total:.2f} s")
    return CleanResult(vertices=Vn, faces=F, uv=uv, texture=texture, center=np.asarray(center),
                       scale=float(scale), meta=meta, render_vertices=rV, render_faces=rF,
                       render_uv=ruv, warnings=warnings, rotation=rotation, colors=colors, render_colors=rcol,
                       cut_edges=cut, render_cut_edges=rcut,
                       **({} if work is None else dict(zip(("work_vertices", "work_triangles", "work_uv",
                                                             "work_colors"), work))))


def _one_closed_surface(topo: dict) -> bool:
    """One connected component, every edge between exactly two faces: the surface of one solid, so no face lies
    inside another part (a fold through itself hides a few faces, which the removal would keep anyway)."""
    return topo.get("components") == 1 and topo.get("boundary_edges") == 0 and topo.get("non_manifold_edges") == 0


def _remove_hidden(V: np.ndarray, F: np.ndarray, uv: np.ndarray | None, colors: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, dict, np.ndarray | None]:
    """Drop the hidden faces and the vertices (with their UVs and colours) no face uses any more; returns the
    notes too, and the (M, 2) vertex pairs (new indices) of the edges the removal opened: kept faces' edges that a
    removed face shared (the renders leave them out of the line drawings: they lie inside the other parts)."""
    res = find_hidden_faces(V, F)
    notes = {"faces_removed": int(res.hidden.sum()), "area_fraction": round(res.area_fraction, 6),
             "seconds": round(res.seconds, 3), "rays": res.rays, "levels": res.levels}
    if res.area_fraction < MIN_AREA_FRACTION or res.hidden.all():
        notes["faces_removed"], notes["area_fraction"] = 0, 0.0
        if res.hidden.any():
            notes["hidden_kept"] = {"faces": int(res.hidden.sum()), "area_fraction": round(res.area_fraction, 6),
                                    "reason": f"below {MIN_AREA_FRACTION:g} of the area"}
        return V, F, uv, colors, notes, None
    cut = np.intersect1d(_edge_keys(F[res.hidden], len(V)), _edge_keys(F[~res.hidden], len(V)))
    V2, F2, uv, colors, remap = drop_faces(V, F, res.hidden, uv, colors)
    notes["vertices_removed"] = int(len(V) - len(V2))
    notes["edges_opened"] = int(len(cut))
    cut_edges = remap[np.stack([cut // len(V), cut % len(V)], axis=1)] if len(cut) else None
    return V2, F2, uv, colors, notes, cut_edges


def _edge_keys(F: np.ndarray, n: int) -> np.ndarray:
    """Unique undirected edges of faces (F, 3) as ``min * n + max``."""
    e = np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    return np.unique(e[:, 0] * np.int64(n) + e[:, 1])


# ----------------------------------------------------------------------------------------------
# writing
# ----------------------------------------------------------------------------------------------

def _rows(buf, rows: np.ndarray, fmt: str, chunk: int = 65536) -> None:
    """``np.savetxt(buf, rows, fmt=fmt)``, the same text, one ``%`` per chunk of rows instead of per row."""
    rows = np.asarray(rows)
    for i in range(0, len(rows), chunk):
        part = rows[i:i + chunk]
        buf.write(((fmt + "\n") * len(part)) % tuple(part.ravel().tolist()))


def _obj_text(V: np.ndarray, F: np.ndarray, uv: np.ndarray | None, mtl: str | None,
              colors: np.ndarray | None = None) -> str:
    import io

    buf = io.StringIO()
    buf.write("# WIR3D cleaned mesh, normalised frame (y-up, unit sphere)\n")
    if mtl:
        buf.write(f"mtllib {mtl}\nusemtl material0\n")
    if colors is not None:  # 'v x y z r g b'
        _rows(buf, np.c_[V, colors], "v %.9g %.9g %.9g %.6g %.6g %.6g")
    else:
        _rows(buf, V, "v %.9g %.9g %.9g")
    if uv is not None:
        _rows(buf, uv, "vt %.9g %.9g")
        f1 = F + 1
        _rows(buf, np.repeat(f1, 2, axis=1), "f %d/%d %d/%d %d/%d")
    else:
        _rows(buf, F + 1, "f %d %d %d")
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

    Files: ``mesh.npz`` (vertices, faces, uv and colors if any, center, scale, rotation unless up = y),
    ``mesh.obj`` (+ ``mesh.mtl`` and ``texture.png``, the texture or atlas, when textured; ``v x y z r g b``
    when coloured), ``render_mesh.npz`` (same keys; decimated copy or the same content), ``work_mesh.npz``
    (same keys; only above ``work_faces``) and
    ``mesh_meta.json``. Returns ``{key: Path}``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}

    def npz(name: str, V, F, uv, colors, cut=None) -> Path:
        arrays = {"vertices": np.asarray(V, np.float64), "faces": np.asarray(F, np.int64),
                  "center": np.asarray(result.center, np.float64), "scale": np.float64(result.scale)}
        if cut is not None:
            arrays["cut_edges"] = np.asarray(cut, np.int64)
        if uv is not None:
            arrays["uv"] = np.asarray(uv, np.float64)
        if result.rotation is not None:
            arrays["rotation"] = np.asarray(result.rotation, np.float64)
        if colors is not None:
            arrays["colors"] = np.asarray(colors, np.float64)
        p = out_dir / name
        with atomic_open(p, "wb") as fh:
            np.savez(fh, **arrays)
        return p

    paths["mesh_npz"] = npz("mesh.npz", result.vertices, result.faces, result.uv, result.colors, result.cut_edges)
    rV = result.render_vertices if result.render_vertices is not None else result.vertices
    rF = result.render_faces if result.render_faces is not None else result.faces
    ruv = result.render_uv if result.render_vertices is not None else result.uv
    rcol = result.render_colors if result.render_vertices is not None else result.colors
    paths["render_mesh_npz"] = npz("render_mesh.npz", rV, rF, ruv, rcol, result.render_cut_edges)
    if result.work_vertices is not None:
        paths["work_mesh_npz"] = npz("work_mesh.npz", result.work_vertices, result.work_triangles, result.work_uv,
                                     result.work_colors)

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
                     "mesh.mtl" if textured else None, result.colors)
    atomic_write_text(obj, text)
    paths["mesh_obj"] = obj

    meta = dict(result.meta)
    meta["files"] = {k: p.name for k, p in paths.items()}
    meta_path = out_dir / "mesh_meta.json"
    atomic_write_text(meta_path, json.dumps(_jsonable(meta), indent=2))
    paths["meta"] = meta_path
    return paths
