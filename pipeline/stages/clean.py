"""CleanMesh: load, validate, repair, remove hidden interiors, normalise, decimate a render copy; writes
``mesh.npz`` & co."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_write_json
from .registry import Stage, StageContext

__all__ = ["STAGE", "load_clean_mesh", "clean_appearance", "load_work_mesh", "work_mesh_file", "WORK_MESH"]

WORK_MESH = "work_mesh.npz"


def run(ctx: StageContext) -> dict:
    from ..mesh.clean import clean_mesh, write_clean_mesh

    m = ctx.cfg.mesh
    res = clean_mesh(ctx.mesh, decimate_above=m.decimate_above, decimate_target=m.decimate_target,
                     merge_tolerance=m.merge_tolerance, up=m.up, remove_interior=m.remove_interior,
                     work_faces=m.work_faces, work_target=m.work_target, floater_size=m.floater_size,
                     ground_share=m.ground_share, log=ctx.log)
    paths = write_clean_mesh(res, ctx.out)
    meta_path = ctx.out / "mesh_meta.json"
    meta = json.loads(meta_path.read_text())
    atomic_write_json(meta_path, meta)
    return {"paths": {k: Path(v).name for k, v in paths.items()}, "seconds": meta.get("seconds")}


def load_clean_mesh(clean_dir: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """(V, 3) vertices, (F, 3) faces of the full-resolution cleaned mesh, and its meta."""
    d = np.load(clean_dir / "mesh.npz")
    meta = json.loads((clean_dir / "mesh_meta.json").read_text())
    return d["vertices"], d["faces"], meta


def clean_appearance(clean_dir: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None,
                                               np.ndarray | None]:
    """(V, F, uv, image (H, W, 3) uint8 as the file holds it (0..255; the colour edges and samples read it as
    / 255, a texel at a time), colors) of the full-resolution cleaned mesh in ``clean_dir``."""
    from PIL import Image

    with np.load(Path(clean_dir) / "mesh.npz") as d:
        V, F = d["vertices"], d["faces"]
        uv = d["uv"] if "uv" in d.files else None
        colors = d["colors"] if "colors" in d.files else None
    tex = Path(clean_dir) / "texture.png"
    image = None
    if tex.is_file() and uv is not None:  # uint8: a 4096^2 photo is 50 MB (as float64 it was 400 MB)
        with Image.open(tex) as im:
            image = np.asarray(im if im.mode == "RGB" else im.convert("RGB"), np.uint8)
    return V, F, uv, image, colors


def work_mesh_file(clean_dir: Path) -> Path:
    """``work_mesh.npz`` where CleanMesh made a work copy (faces > ``mesh.work_faces``), else ``mesh.npz``."""
    w = Path(clean_dir) / WORK_MESH
    return w if w.is_file() else Path(clean_dir) / "mesh.npz"


def load_work_mesh(clean_dir: Path) -> tuple[np.ndarray, np.ndarray, bool]:
    """(V, 3) vertices and (F, 3) faces of the mesh the approximate stages work on (keypoints, mesh contours):
    the decimated work copy above ``mesh.work_faces``, else the full cleaned mesh; and whether it is the copy."""
    f = work_mesh_file(clean_dir)
    with np.load(f) as d:
        return d["vertices"], d["faces"], f.name == WORK_MESH


# version 4: one closed component skips the interior search (mesh_meta.json says so); 5: the edges the interior
# removal opened (``cut_edges`` in mesh.npz / render_mesh.npz), which the renders leave out of the line drawings;
# 6: floaters removed (mesh.floater_size), holes reported; 7: the non-manifold edges the split leaves are kept again
# 8: a tilted ground plane levelled (mesh.ground_share); 9: the ground's height and the surface under it recorded
STAGE = Stage(name="clean", task="CleanMesh", title="clean mesh", inputs=(), claims=("mesh.*",),
              externals=("mesh",), version=9, run=run)
