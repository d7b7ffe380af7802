"""Multi-view stability of lifted line evidence, ``evidence.npz`` and its picture.

An evidence point is a line pixel of one training view lifted to 3D (:mod:`pipeline.evidence.lift`).
Its **stability** is the share of the views that *see* it in which it lies within ``radius_px`` of a
line pixel of that view:

* *seen* by view k: it projects inside the image, in front of the camera, and its projected depth
  ``d <= D_k * (1 + rel_tol)`` with ``D_k`` the view's depth map at the projected pixel. ``rel_tol``
  (default 0.02, 2 % of the depth: ~0.04 units at the camera distance 2.2, a few pixel footprints)
  absorbs the lifting error of one pixel and the depth-map sampling. With ``depth_window = 3``
  (default) ``D_k`` is the *maximum* over the 3x3 pixels around the projection (background = inf
  counts as "nothing in front"): points on or next to a silhouette or crease of view k, where the
  depth map jumps within a pixel, are not falsely occluded by the nearer side. ``depth_window = 1``
  is the plain test at the nearest pixel. With ``max_incidence_deg`` (default 75; None = off) the
  surface under the projection must also face the view: the normal of view k's depth map there
  (:func:`pipeline.evidence.lift.pixel_normals`; the nearest surface pixel of the 3x3 window when
  the projection falls on background) makes at most that angle with the ray, and a view where it is
  unknown does not count. A grazing view says nothing either way: a pixel there spans a long stretch
  of surface, so 1.5 px in the image is no evidence of the same 3D line, and a real line seen
  obliquely misses its own strokes by more than the depth tolerance. The source view of a
  silhouette point is itself grazing, so a contour generator that slides with the view scores ~0,
  and a crease, texture edge or thin rim (ears, horns) seen from the views that face it ~1.
* *near a line*: a line pixel of the view (``ink > mask_threshold``, default 0.25) has its centre
  within ``radius_px`` (default 1.5 px) of the projection **and** (``line_rel_tol``, default 0.02;
  None = the image test alone) that line pixel's own lifted depth agrees with the point's depth in
  that view within ``line_rel_tol`` x depth plus ``2 radius_px`` pixel footprints x tan(incidence)
  (what a surface at that incidence climbs across the search window, with a margin for its
  curvature). The depth check separates lines that only meet in the image: a body point just
  behind a leg's outline, or a point near a silhouette, where the surface is foreshortened
  quadratically. The mask is more generous than the lifted pixels (``ink > 0.5``): Freestyle
  strokes of ~1.3 px are anti-aliased, and where a stroke runs between pixel centres no pixel
  reaches 0.5 (a 1 px stroke at 128^2 has 6x more pixels above 0.25 than above 0.5); a 0.5 mask
  full of gaps would read as "no line here".

Measured (16 views at 128^2, Freestyle visible lines): the points within 0.02 of a unit cube's edges
have median stability 1.0, a sphere's silhouette points 0.0; with the image test alone (no incidence
and no depth check) 1.0 and 0.5, which is why both checks exist. On spot's 48 views at 224^2 the
ears, horns, hooves, the tail crease and the snout rim come out red, the back and belly outlines blue.

The source view counts like any other when it faces the point (a point is always near its own
line). ``seen`` (stored with the evidence) is the number of views the share is taken over: a
stability from 2 views is weaker evidence than one from 30.

Two kinds: ``KIND_GEOMETRY`` (0) from the Freestyle lines, ``KIND_TEXTURE`` (1) from an optional
second ink stack (Canny edges of the surface renders); texture points are scored against the texture
stack, and texture pixels within ``texture_exclude_px`` of a Freestyle line of the same view are left
to the geometry kind. Points are voxel-deduplicated per kind before scoring.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from scipy import ndimage

from .lift import camera_arrays, lift_lines, project_np

__all__ = ["KIND_GEOMETRY", "KIND_TEXTURE", "EVIDENCE_KEYS", "default_voxel", "voxel_downsample", "line_masks",
           "stability", "evidence_from_arrays", "build_evidence", "write_evidence", "read_evidence",
           "stability_colors", "evidence_picture", "texture_evidence"]

KIND_GEOMETRY = 0
KIND_TEXTURE = 1
# Arrays of an evidence dict / evidence.npz (``seen`` = number of views that see the point).
EVIDENCE_KEYS = ("points", "normals", "kind", "stability", "view", "seen")


def _as_stack(ink, name: str) -> np.ndarray:
    a = np.asarray(ink, dtype=np.float32)
    if a.ndim == 4:
        if a.shape[1] != 1:
            raise ValueError(f"{name} must be (V, 1, R, R) or (V, R, R), got {a.shape}")
        a = a[:, 0]
    if a.ndim != 3:
        raise ValueError(f"{name} must be (V, 1, R, R) or (V, R, R), got {a.shape}")
    return a


def default_voxel(cameras: Sequence) -> float:
    """Half the footprint of a pixel at the distance of the origin (radius / focal / 2): ~0.0057 at 224^2."""
    c = cameras[0]
    return 0.5 * float(c.radius) / float(c.focal_px)


def voxel_downsample(points: np.ndarray, normals: np.ndarray, view: np.ndarray, voxel: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Merge the points of each ``voxel``-sized grid cell (voxel <= 0: no merging).

    Returns ``(points, normals, view, count)``: cell means of the points, the mean of the members'
    non-zero normals re-normalised (zero where none, or where they cancel), the view of the cell's
    first member and the member count; cells in lexicographic order of their grid index.
    """
    P = len(points)
    if P == 0 or voxel <= 0:
        return points, normals, view, np.ones(P, dtype=np.int32)
    key = np.floor(points.astype(np.float64) / voxel).astype(np.int64)
    _, first, inv, cnt = np.unique(key, axis=0, return_index=True, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    G = len(first)
    p = np.zeros((G, 3))
    np.add.at(p, inv, points.astype(np.float64))
    p /= cnt[:, None]
    n = np.zeros((G, 3))
    np.add.at(n, inv, normals.astype(np.float64))
    norm = np.linalg.norm(n, axis=1)
    n_nonzero = np.bincount(inv, weights=(np.abs(normals).sum(1) > 0).astype(np.float64), minlength=G)
    good = norm > 0.5 * np.maximum(n_nonzero, 1)     # members roughly agree
    n[good] /= norm[good, None]
    n[~good] = 0.0
    return p.astype(np.float32), n.astype(np.float32), view[first].astype(np.int32), cnt.astype(np.int32)


def line_masks(ink, threshold: float = 0.5) -> np.ndarray:
    """(V, R, R) bool line masks ``ink > threshold`` of an ink stack (V, 1, R, R) or (V, R, R)."""
    return _as_stack(ink, "ink") > threshold


def stability(points: np.ndarray, masks: np.ndarray, depth: np.ndarray, cameras: Sequence, *,
              radius_px: float = 1.5, rel_tol: float = 0.02, depth_window: int = 3,
              line_rel_tol: float | None = 0.02, max_incidence_deg: float | None = 75.0,
              fill_radius: int = 1, snap_rel: float = 0.05, max_rel_jump: float = 0.05
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stability of world points against the line masks of the views (see the module docstring).

    Args:
        points: (P, 3) world points. masks: (V, R, R) bool line masks. depth: (V, R, R) depth maps.
        cameras: V cameras. radius_px, rel_tol, depth_window, line_rel_tol, max_incidence_deg: see
            the module docstring.
        fill_radius, snap_rel: how the views' line pixels get their depth (as when lifting them).
        max_rel_jump: depth-map normals (:func:`pipeline.evidence.lift.pixel_normals`).

    Returns:
        ``stability (P,) float32`` (0 where no view sees the point), ``seen (P,) int32`` (number of
        views that see it), ``near (P,) int32`` (of those, how many have a line within ``radius_px``).
    """
    from .lift import line_depth_map, pixel_normals, snap_depth

    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    masks = np.asarray(masks, dtype=bool)
    depth = np.asarray(depth, dtype=np.float32)
    c2w, w2c, focal, res = camera_arrays(cameras)
    V = len(cameras)
    if masks.shape != (V, res, res) or depth.shape != (V, res, res):
        raise ValueError(f"masks {masks.shape} / depth {depth.shape} do not match {V} cameras at {res}^2")
    cos_max = None if max_incidence_deg is None else float(np.cos(np.radians(max_incidence_deg)))
    # Candidate line pixels: every pixel centre within radius_px of a point lies in the
    # (2h + 1)^2 block around the point's nearest pixel.
    h = max(0, int(np.ceil(radius_px + 0.5)) - 1)
    off = np.arange(-h, h + 1)
    oi, oj = (o.ravel() for o in np.meshgrid(off, off, indexing="ij"))
    seen = np.zeros(len(points), dtype=np.int32)
    near = np.zeros(len(points), dtype=np.int32)
    for k in range(V):
        uv, d = project_np(points, w2c[k], focal, res)
        inside = (d > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < res) & (uv[:, 1] >= 0) & (uv[:, 1] < res)
        idx = np.flatnonzero(inside)
        if len(idx) == 0:
            continue
        u, v, dd = uv[idx, 0], uv[idx, 1], d[idx]
        col = np.minimum(u.astype(np.int64), res - 1)
        row = np.minimum(v.astype(np.int64), res - 1)
        D = depth[k]
        if depth_window > 1:
            D = ndimage.maximum_filter(D, size=int(depth_window), mode="nearest")
        ok = dd <= D[row, col] * (1.0 + rel_tol)            # inf (background) never occludes
        idx, u, v, dd, row, col = idx[ok], u[ok], v[ok], dd[ok], row[ok], col[ok]
        slope = np.zeros(len(idx))                           # tan(incidence) of the surface there
        if cos_max is not None and len(idx):
            # The surface under the projection (the nearest surface pixel of the 3x3 window where the
            # projection falls on background) must face the view: grazing views say nothing.
            _d, sr, sc, has = snap_depth(depth[k], row, col, 1, 0.0)
            nrm = pixel_normals(depth[k], sr, sc, c2w[k], focal, res, max_rel_jump=max_rel_jump)
            ray = c2w[k, :3, 3] - points[idx]
            cos = np.abs((nrm * ray).sum(1)) / np.maximum(np.linalg.norm(ray, axis=1), 1e-12)
            ok = has & (cos >= cos_max)
            slope = np.sqrt(np.maximum(1.0 - cos ** 2, 0.0)) / np.maximum(cos, 1e-6)
            idx, u, v, dd, row, col, slope = idx[ok], u[ok], v[ok], dd[ok], row[ok], col[ok], slope[ok]
        seen[idx] += 1
        if len(idx) == 0 or not masks[k].any():
            continue
        if line_rel_tol is None:
            line_d = np.where(masks[k], np.float32(0.0), np.float32(np.inf))
        else:
            line_d = line_depth_map(masks[k], depth[k], fill_radius=fill_radius, snap_rel=snap_rel)
        rr = row[:, None] + oi[None]
        cc = col[:, None] + oj[None]
        valid = (rr >= 0) & (rr < res) & (cc >= 0) & (cc < res)
        rr, cc = np.clip(rr, 0, res - 1), np.clip(cc, 0, res - 1)
        close = valid & masks[k][rr, cc]
        close &= (cc + 0.5 - u[:, None]) ** 2 + (rr + 0.5 - v[:, None]) ** 2 <= radius_px ** 2
        if line_rel_tol is not None:
            # Depth agreement: line_rel_tol x depth, plus what a surface at this incidence climbs
            # over the search radius (radius_px pixel footprints x tan(incidence)).
            tol = line_rel_tol * dd + 2.0 * radius_px * (dd / focal) * slope
            close &= np.abs(line_d[rr, cc] - dd[:, None]) <= tol[:, None]
        near[idx[close.any(axis=1)]] += 1
    stab = np.where(seen > 0, near / np.maximum(seen, 1), 0.0).astype(np.float32)
    return stab, seen, near


def evidence_from_arrays(ink, depth, cameras: Sequence, *, canny_ink=None, radius_px: float = 1.5,
                         rel_tol: float = 0.02, depth_window: int = 3, line_rel_tol: float | None = 0.02,
                         max_incidence_deg: float | None = 75.0, voxel: float | None = None,
                         threshold: float = 0.5, mask_threshold: float = 0.25, fill_radius: int = 1,
                         snap_rel: float = 0.05, texture_exclude_px: float = 1.5,
                         max_rel_jump: float = 0.05) -> dict[str, np.ndarray]:
    """3D line evidence from in-memory stacks (what :func:`build_evidence` runs on a render folder).

    Args:
        ink: (V, 1, R, R) visible-only line ink (``freestyle_visible``). Hidden-line drawings do not
            work: a hidden line has no depth in the depth map.
        depth: (V, R, R) planar depth, inf = background.
        cameras: the V cameras of the views.
        canny_ink: optional (V, 1, R, R) texture-edge ink (e.g. ``pipeline.render.targets.canny_ink``
            of the surface renders) -> ``KIND_TEXTURE`` points.
        radius_px, rel_tol, depth_window, line_rel_tol, max_incidence_deg: stability test (module docstring).
        voxel: dedup cell size in world units; None = :func:`default_voxel` (half a pixel footprint),
            0 = keep every lifted pixel.
        threshold, fill_radius, snap_rel, max_rel_jump: lifting (:func:`pipeline.evidence.lift.lift_lines`).
        mask_threshold: ink level of a line pixel in the stability test (module docstring).
        texture_exclude_px: texture pixels within this distance of a Freestyle line pixel of the same
            view are not lifted as texture (they are geometry lines already).

    Returns:
        dict with ``points (P, 3) float32``, ``normals (P, 3) float32`` (unit or zero), ``kind (P,) int8``,
        ``stability (P,) float32`` in [0, 1], ``view (P,) int32`` (source view), ``seen (P,) int32``.
    """
    ink = _as_stack(ink, "ink")
    depth = np.asarray(depth, dtype=np.float32)
    if voxel is None:
        voxel = default_voxel(cameras)
    common = dict(threshold=threshold, fill_radius=fill_radius, snap_rel=snap_rel, max_rel_jump=max_rel_jump)
    parts = []
    geo_mask = ink > mask_threshold
    stacks = [(KIND_GEOMETRY, ink, geo_mask)]
    if canny_ink is not None:
        tex = _as_stack(canny_ink, "canny_ink")
        if tex.shape != ink.shape:
            raise ValueError(f"canny_ink {tex.shape} and ink {ink.shape} differ")
        tex_mask = tex > mask_threshold
        lift_tex = tex.copy()
        if texture_exclude_px > 0:
            for k in range(len(tex)):
                if geo_mask[k].any():
                    lift_tex[k][ndimage.distance_transform_edt(~geo_mask[k]) <= texture_exclude_px] = 0.0
        stacks.append((KIND_TEXTURE, lift_tex, tex_mask))
    for kind, stack, mask in stacks:
        p, n, v = lift_lines(stack, depth, cameras, **common)
        p, n, v, _cnt = voxel_downsample(p, n, v, float(voxel))
        s, seen, _near = stability(p, mask, depth, cameras, radius_px=radius_px, rel_tol=rel_tol,
                                   depth_window=depth_window, line_rel_tol=line_rel_tol,
                                   max_incidence_deg=max_incidence_deg, fill_radius=fill_radius,
                                   snap_rel=snap_rel, max_rel_jump=max_rel_jump)
        parts.append({"points": p, "normals": n, "kind": np.full(len(p), kind, dtype=np.int8),
                      "stability": s, "view": v.astype(np.int32), "seen": seen.astype(np.int32)})
    return {k: np.concatenate([pt[k] for pt in parts]) for k in EVIDENCE_KEYS}


def build_evidence(render_dir: str | Path, *, canny_ink=None, lines: str = "auto", **kwargs) -> dict[str, np.ndarray]:
    """3D line evidence of a render folder (``cameras.json``, ``depth/``, ``freestyle_visible/``).

    Args:
        render_dir: folder written by :func:`pipeline.render.render_views` with the kinds ``depth``
            and ``freestyle_visible`` (or ``freestyle`` rendered with ``hidden_lines = false``).
        canny_ink: optional (V, 1, R, R) texture-edge ink -> texture evidence.
        lines: ``"auto"`` (:func:`pipeline.evidence.renders.visible_line_kind`), or the line folder name.
        **kwargs: :func:`evidence_from_arrays` options.

    Returns:
        the evidence dict (:func:`evidence_from_arrays`).
    """
    from .renders import load_cameras, load_depth, load_line_ink, visible_line_kind

    render_dir = Path(render_dir)
    kind = visible_line_kind(render_dir) if lines == "auto" else lines
    cams = load_cameras(render_dir)
    return evidence_from_arrays(load_line_ink(render_dir, kind), load_depth(render_dir), cams,
                                canny_ink=canny_ink, **kwargs)


def write_evidence(path_npz: str | Path, ev: dict) -> Path:
    """Write an evidence dict to ``evidence.npz`` atomically (keys :data:`EVIDENCE_KEYS`, uncompressed)."""
    from pipeline.io.atomic import atomic_open

    missing = [k for k in EVIDENCE_KEYS if k not in ev]
    if missing:
        raise ValueError(f"evidence lacks {missing}")
    path = Path(path_npz)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path, "wb") as f:
        np.savez(f, **{k: np.asarray(ev[k]) for k in EVIDENCE_KEYS})
    return path


def read_evidence(path_npz: str | Path) -> dict[str, np.ndarray]:
    """Read ``evidence.npz`` back (a dict of arrays, :data:`EVIDENCE_KEYS`)."""
    with np.load(path_npz) as d:
        return {k: d[k] for k in d.files}


def stability_colors(s: np.ndarray) -> np.ndarray:
    """(P,) stability in [0, 1] -> (P, 3) uint8: blue (0) -> cyan -> yellow -> red (1)."""
    stops = np.array([[40, 60, 255], [0, 200, 255], [255, 220, 0], [230, 20, 20]], dtype=np.float64)
    x = np.clip(np.asarray(s, dtype=np.float64), 0, 1) * (len(stops) - 1)
    i = np.minimum(x.astype(np.int64), len(stops) - 2)
    t = (x - i)[:, None]
    return ((1 - t) * stops[i] + t * stops[i + 1]).round().astype(np.uint8)


def evidence_picture(ev: dict, cameras: Sequence, path_png: str | Path, *, depth=None, background=None,
                     scale: int = 2, kinds: Sequence[int] | None = None, rel_tol: float = 0.02,
                     per_row: int = 4) -> Path:
    """A PNG of the evidence points drawn into a few views, coloured by stability (blue low -> red high).

    Args:
        ev: evidence dict. cameras: the views to draw (one panel each; e.g. 4 of the training views).
        path_png: output file.
        depth: optional (len(cameras), R, R) depth maps of those views: only the points each view sees
            are drawn (else all, far to near).
        background: optional (len(cameras), 1, R, R) ink drawn faintly in grey under the points.
        scale: upscaling of each panel; a point is a ``scale`` x ``scale`` square.
        kinds: which kinds to draw (default all).
        rel_tol: depth tolerance of the visibility test with ``depth``.
    """
    from PIL import Image, ImageDraw

    pts = np.asarray(ev["points"], dtype=np.float64)
    st = np.asarray(ev["stability"], dtype=np.float64)
    if kinds is not None:
        keep = np.isin(np.asarray(ev["kind"]), list(kinds))
        pts, st = pts[keep], st[keep]
    _c2w, w2c, focal, res = camera_arrays(cameras)
    col = stability_colors(st)
    R = res * scale
    panels = []
    for k in range(len(cameras)):
        img = np.full((R, R, 3), 255, dtype=np.uint8)
        if background is not None:
            b = _as_stack(background, "background")[k]
            g = (255 - 110 * np.clip(b, 0, 1)).astype(np.uint8)
            img[:] = np.kron(g, np.ones((scale, scale), dtype=np.uint8))[..., None]
        uv, d = project_np(pts, w2c[k], focal, res)
        ok = (d > 1e-6) & (uv[:, 0] >= 0) & (uv[:, 0] < res) & (uv[:, 1] >= 0) & (uv[:, 1] < res)
        if depth is not None:
            D = ndimage.maximum_filter(np.asarray(depth[k], dtype=np.float32), size=3, mode="nearest")
            ref = np.full(len(pts), np.inf)
            ref[ok] = D[np.minimum(uv[ok, 1].astype(int), res - 1), np.minimum(uv[ok, 0].astype(int), res - 1)]
            ok &= d <= ref * (1 + rel_tol)
        idx = np.flatnonzero(ok)
        # With depth maps: stable points drawn last (on top); without: far to near.
        idx = idx[np.argsort(st[idx], kind="stable")] if depth is not None else idx[np.argsort(-d[idx], kind="stable")]
        x = np.minimum((uv[idx, 0] * scale).astype(int), R - 1)
        y = np.minimum((uv[idx, 1] * scale).astype(int), R - 1)
        for dy in range(scale):
            for dx in range(scale):
                img[np.minimum(y + dy, R - 1), np.minimum(x + dx, R - 1)] = col[idx]
        panels.append(Image.fromarray(img))
    gap, bar_h = 4, 14
    cols = min(per_row, len(panels))
    rows = (len(panels) + cols - 1) // cols
    W = cols * R + (cols + 1) * gap
    sheet = Image.new("RGB", (W, rows * R + (rows + 1) * gap + bar_h + gap), (160, 160, 160))
    for i, p in enumerate(panels):
        r, c = divmod(i, cols)
        sheet.paste(p, (gap + c * (R + gap), gap + r * (R + gap)))
    # Legend: stability 0 (left) .. 1 (right).
    bar = stability_colors(np.linspace(0, 1, W - 2 * gap))[None].repeat(bar_h, axis=0)
    sheet.paste(Image.fromarray(bar), (gap, rows * R + (rows + 1) * gap))
    draw = ImageDraw.Draw(sheet)
    draw.text((gap + 2, rows * R + (rows + 1) * gap + 1), "stability 0", fill=(255, 255, 255))
    draw.text((W - gap - 14, rows * R + (rows + 1) * gap + 1), "1", fill=(0, 0, 0))
    path = Path(path_png)
    path.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(path)
    return path


def texture_evidence(renders, lines: np.ndarray, *, radius_px: float = 1.5) -> dict[str, np.ndarray]:
    """The line evidence of a render set (a :class:`pipeline.render.targets.RenderSet` with visible Freestyle lines
    and depth maps) whose texture kind (1) is the texture lines ``lines`` (V, R, R) of its albedo renders: what the
    texture strokes and the weight-free keypoints lift (:func:`evidence_from_arrays`)."""
    return evidence_from_arrays(renders.freestyle_visible.numpy(), renders.depth.numpy(), renders.cameras,
                                canny_ink=np.asarray(lines)[:, None], radius_px=radius_px)
