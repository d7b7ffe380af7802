"""The border a scan's cut through its ground leaves, left out of the training line drawings.

A photogrammetry scan of an object on a bench holds a patch of the bench, which ends where the photos stopped.
Freestyle draws that end as a border line: on the shared scan it is the longest line of every view (three
bounding-box diagonals long), a ragged outline of no object. CleanMesh finds the ground plane
(:func:`pipeline.mesh.ground.ground_rotation`); :func:`ground_height` says whether it is a ground (it holds
``mesh.ground_share`` of the surface, stands level after the levelling, and at most :data:`MAX_BELOW` of the surface
lies under it: a seat has the legs). The border loops of the render copy that lie on it (their vertices' median
distance within :data:`pipeline.mesh.ground.RAGGED` of the bounding-box diagonal) are erased from the training
views' drawings: from the visible-line drawing where a depth test finds them visible, from the hidden-line drawing
wherever they run except where the visible drawing still inks (a hidden-line drawing holds every visible line). A
mesh without such a ground renders as before.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..geometry.cameras import Camera

__all__ = ["MAX_BELOW", "ground_height", "ground_borders", "border_masks", "erase_ground_borders"]

#: at most this share of the surface lies under a ground
MAX_BELOW = 0.02
#: a border point is visible where its depth is within this relative margin of the nearest surface around its pixel
DEPTH_MARGIN = 0.01


def ground_height(meta: dict) -> float | None:
    """The ground's y in the normalised frame of the cleaned mesh whose ``mesh_meta.json`` is ``meta``, or None
    where CleanMesh found no ground (no plane of ``mesh.ground_share``, one tilted beyond the levelling, or one with
    more than :data:`MAX_BELOW` of the surface under it)."""
    from ..mesh.ground import MIN_TILT

    g, share = meta.get("ground"), float((meta.get("parameters") or {}).get("ground_share", 0.0))
    if not g or "height" not in g or share <= 0 or g["share"] < share or g.get("below", 1.0) > MAX_BELOW:
        return None
    if not (g["levelled"] or g["tilt_deg"] < MIN_TILT):   # levelled: it stood within MAX_TILT; else level already
        return None
    norm = meta["normalization"]
    return (float(g["height"]) - float(norm["center"][1])) / float(norm["scale"])


def ground_borders(V: np.ndarray, F: np.ndarray, height: float) -> np.ndarray:
    """The border edges (k, 2, 3) of the mesh ``V`` (n, 3), ``F`` (m, 3) (welded by position: a textured copy's
    UV seams are no border) whose loop lies on the plane y = ``height`` (its vertices' median distance within
    :data:`pipeline.mesh.ground.RAGGED` of the bounding-box diagonal); (0, 2, 3) where none does."""
    from ..mesh.ground import RAGGED
    from ..mesh.pieces import boundary_loops

    P, border, loop = boundary_loops(np.asarray(V, np.float64), F)
    if len(border) == 0:
        return np.zeros((0, 2, 3))
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    off = np.abs(P[:, 1] - height)
    vertex_loop = np.zeros(len(P), np.int64)
    vertex_loop[border] = loop[:, None]
    on = np.unique(border)                               # the border's vertices, grouped by their loop
    order = np.argsort(vertex_loop[on], kind="stable")
    labels, dist = vertex_loop[on][order], off[on][order]
    first = np.flatnonzero(np.r_[True, labels[1:] != labels[:-1]])
    median = np.array([np.median(d) for d in np.split(dist, first[1:])])
    flat = np.zeros(loop.max() + 1, bool)
    flat[labels[first]] = median <= RAGGED * diag
    return P[border[flat[loop]]]


def border_masks(segments: np.ndarray, camera: Camera, depth: np.ndarray, width_px: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The pixels (res, res) bool the segments (k, 2, 3) draw in ``camera``: where they are visible (no surface of
    the planar ``depth`` (res, res) image, inf on the background, nearer than :data:`DEPTH_MARGIN` of theirs in
    the pixel's 3 x 3 neighbourhood) and wherever they run; both grown to a stroke of ``width_px`` plus a pixel of
    anti-aliased rim."""
    import torch
    from scipy.ndimage import binary_dilation, maximum_filter

    from ..geometry.cameras import project

    res = camera.res
    seen, every = np.zeros((res, res), bool), np.zeros((res, res), bool)
    if len(segments) == 0:
        return seen, every
    ends, z = project(torch.as_tensor(segments.reshape(-1, 3), dtype=torch.float64), [camera])
    ends, z = ends[0].numpy().reshape(-1, 2, 2), z[0].numpy().reshape(-1, 2)
    steps = np.clip(np.ceil(2.0 * np.linalg.norm(ends[:, 1] - ends[:, 0], axis=1)), 1, 4 * res).astype(int)
    t = np.concatenate([np.linspace(0.0, 1.0, s + 1) for s in steps])
    seg = np.repeat(np.arange(len(steps)), steps + 1)
    uv = ends[seg, 0] + t[:, None] * (ends[seg, 1] - ends[seg, 0])
    # planar depth is affine in the 3D point, so interpolate the 3D point and take its depth: 1/z is what is linear
    # in the image, hence the perspective-correct weight
    w = t / z[seg, 1] / ((1.0 - t) / z[seg, 0] + t / z[seg, 1])
    zz = (1.0 - w) * z[seg, 0] + w * z[seg, 1]
    col, row = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    inside = (col >= 0) & (col < res) & (row >= 0) & (row < res) & (zz > 0)
    col, row, zz = col[inside], row[inside], zz[inside]
    far = maximum_filter(np.where(np.isfinite(depth), depth, np.inf), size=3)
    vis = zz <= far[row, col] * (1.0 + DEPTH_MARGIN)
    every[row, col] = True
    seen[row[vis], col[vis]] = True
    grow = max(1, int(np.ceil(0.5 * width_px)))
    return binary_dilation(seen, iterations=grow), binary_dilation(every, iterations=grow)


def erase_ground_borders(out_dir: Path, clean_dir: Path, cameras: list[Camera], width_px: float) -> dict | None:
    """Erase the ground's border (:func:`ground_borders`) from the ``freestyle_visible/`` and ``freestyle/``
    drawings of the render folder ``out_dir`` (its ``depth/`` renders of ``cameras``); None where the cleaned mesh
    in ``clean_dir`` has no ground or no border on it, else ``{"edges", "pixels_erased"}``."""
    from PIL import Image

    height = ground_height(json.loads((Path(clean_dir) / "mesh_meta.json").read_text()))
    if height is None:
        return None
    with np.load(Path(clean_dir) / "render_mesh.npz") as d:
        segments = ground_borders(d["vertices"], d["faces"], height)
    if len(segments) == 0:
        return None
    out, erased = Path(out_dir), 0
    for i, cam in enumerate(cameras):
        name = f"{i:04d}.png"
        seen, every = border_masks(segments, cam, np.load(out / "depth" / f"{i:04d}.npy"), width_px)
        vis = np.asarray(Image.open(out / "freestyle_visible" / name).convert("L")).copy()
        erased += int((seen & (vis < 255)).sum())
        vis[seen] = 255
        Image.fromarray(vis).save(out / "freestyle_visible" / name)
        lines = np.asarray(Image.open(out / "freestyle" / name).convert("L")).copy()
        erased += int((every & (lines < 255) & (vis == 255)).sum())
        lines[every] = vis[every]           # what the visible drawing still inks there, no more
        Image.fromarray(lines).save(out / "freestyle" / name)
    return {"edges": int(len(segments)), "pixels_erased": erased}
