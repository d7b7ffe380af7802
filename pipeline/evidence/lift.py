"""Lift line pixels to 3D with the depth maps: the exact inverse of :func:`pipeline.geometry.cameras.project`.

Convention (``pipeline/geometry/cameras.py``): pixel (row ``i``, col ``j``) has centre
``(u, v) = (j + 0.5, i + 0.5)``, row 0 is the top; with ``c = res / 2`` and ``f`` the focal length in
pixels, a camera-frame point ``(x, y, z)`` (OpenGL: x right, y up, looking down -z) projects to
``u = c + f x / d``, ``v = c - f y / d`` with planar depth ``d = -z``. The inverse used here is::

    x = (u - c) d / f,   y = -(v - c) d / f,   z = -d,   world = cam_to_world @ (x, y, z, 1)

All numpy, float64 inside; no torch. The functions take :class:`~pipeline.geometry.cameras.Camera`
objects (they only read ``cam_to_world()``, ``focal_px`` and ``res``).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["camera_arrays", "project_np", "unproject", "unproject_pixels", "pixel_normals", "snap_depth",
           "line_depth_map", "lift_lines"]


def camera_arrays(cameras: Sequence) -> tuple[np.ndarray, np.ndarray, float, int]:
    """``(cam_to_world (V, 4, 4), world_to_cam (V, 4, 4), focal_px, res)`` of cameras sharing res and fov."""
    if len(cameras) == 0:
        raise ValueError("need at least one camera")
    res, fov = cameras[0].res, cameras[0].fov_deg
    if any(c.res != res or c.fov_deg != fov for c in cameras):
        raise ValueError("all cameras must share res and fov")
    c2w = np.stack([np.asarray(c.cam_to_world(), dtype=np.float64) for c in cameras])
    return c2w, np.linalg.inv(c2w), float(cameras[0].focal_px), int(res)


def project_np(points: np.ndarray, w2c: np.ndarray, focal: float, res: int) -> tuple[np.ndarray, np.ndarray]:
    """numpy twin of :func:`pipeline.geometry.cameras.project_points` for one view.

    Args:
        points: (P, 3) world points. w2c: (4, 4) world-to-camera (OpenGL axes).

    Returns:
        uv (P, 2) pixels (u = column, v = row) and planar depth (P,) (positive in front). Points at or
        behind the camera plane get depth <= 0 and meaningless uv (the caller masks them).
    """
    pc = points @ w2c[:3, :3].T + w2c[:3, 3]
    depth = -pc[:, 2]
    z = np.maximum(depth, 1e-6)
    c = 0.5 * float(res)
    uv = np.stack([c + focal * pc[:, 0] / z, c - focal * pc[:, 1] / z], axis=1)
    return uv, depth


def unproject(uv: np.ndarray, depth: np.ndarray, c2w: np.ndarray, focal: float, res: int) -> np.ndarray:
    """Pixel coordinates (N, 2) (u = column, v = row, continuous) and planar depth (N,) -> world (N, 3)."""
    uv = np.asarray(uv, dtype=np.float64)
    d = np.asarray(depth, dtype=np.float64)
    c = 0.5 * float(res)
    pc = np.stack([(uv[:, 0] - c) * d / focal, -(uv[:, 1] - c) * d / focal, -d], axis=1)
    return pc @ c2w[:3, :3].T + c2w[:3, 3]


def unproject_pixels(rows: np.ndarray, cols: np.ndarray, depth: np.ndarray, c2w: np.ndarray, focal: float,
                     res: int) -> np.ndarray:
    """Pixel centres (row ``i``, col ``j``) -> ``(j + 0.5, i + 0.5)`` unprojected with ``depth`` (N,)."""
    uv = np.stack([np.asarray(cols, dtype=np.float64) + 0.5, np.asarray(rows, dtype=np.float64) + 0.5], axis=1)
    return unproject(uv, depth, c2w, focal, res)


def pixel_normals(depth_map: np.ndarray, rows: np.ndarray, cols: np.ndarray, c2w: np.ndarray, focal: float,
                  res: int, *, max_rel_jump: float = 0.05) -> np.ndarray:
    """Surface normals at pixels from the depth map's local gradient.

    Per image axis the tangent is the central difference of the unprojected 4-neighbours, or the
    one-sided difference where only one neighbour is usable (at a silhouette or crease only one side
    belongs to the pixel's surface); ``n = t_down x t_right`` normalised and turned towards the
    camera. A neighbour is unusable when it is background / outside the image or its depth differs
    from the pixel's by more than ``max_rel_jump`` x depth (a depth discontinuity, or a surface
    seen very obliquely). A normal is *unreliable* and returned as zeros when the pixel itself is
    background or an axis has no usable neighbour. Near creases the normal mixes the two faces'.

    Returns:
        (N, 3) float64 unit normals in the world frame, or zero rows.
    """
    R = depth_map.shape[0]
    rows = np.asarray(rows, dtype=np.int64)
    cols = np.asarray(cols, dtype=np.int64)
    out = np.zeros((len(rows), 3))
    if len(rows) == 0:
        return out
    d0 = depth_map[rows, cols].astype(np.float64)
    ok = np.isfinite(d0)
    d0s = np.where(ok, d0, 0.0)
    X0 = unproject_pixels(rows, cols, d0s, c2w, focal, res)

    def neighbour(di: int, dj: int) -> tuple[np.ndarray, np.ndarray]:
        r, c = rows + di, cols + dj
        inside = (r >= 0) & (r < R) & (c >= 0) & (c < R)
        r, c = np.clip(r, 0, R - 1), np.clip(c, 0, R - 1)
        d = depth_map[r, c].astype(np.float64)
        with np.errstate(invalid="ignore"):
            usable = inside & ok & np.isfinite(d) & (np.abs(d - d0s) <= max_rel_jump * d0s)
        return unproject_pixels(r, c, np.where(usable, d, 0.0), c2w, focal, res), usable

    tangents = []
    for (a, b) in (((1, 0), (-1, 0)), ((0, 1), (0, -1))):          # down / up, right / left
        Xp, okp = neighbour(*a)
        Xm, okm = neighbour(*b)
        t = np.where((okp & okm)[:, None], 0.5 * (Xp - Xm),
                     np.where(okp[:, None], Xp - X0, np.where(okm[:, None], X0 - Xm, 0.0)))
        ok &= okp | okm
        tangents.append(t)
    nn = np.cross(tangents[0], tangents[1])                           # down x right points at the camera
    norm = np.linalg.norm(nn, axis=1)
    ok &= norm > 1e-12
    nn[ok] /= norm[ok, None]
    flip = (nn * (c2w[:3, 3] - X0)).sum(1) < 0
    nn[flip] *= -1.0
    out[ok] = nn[ok]
    return out


def snap_depth(depth_map: np.ndarray, rows: np.ndarray, cols: np.ndarray, radius: int, snap_rel: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The depth (and the pixel it comes from) each line pixel is lifted with.

    A pixel keeps its own depth unless it is background, or (``snap_rel > 0``) its depth exceeds the
    smallest finite depth of its ``(2 radius + 1)^2`` window by more than ``snap_rel`` x that depth (a
    depth discontinuity: the stroke of an occluding contour straddles it and belongs to the near
    side). Such a pixel takes the window's smallest finite depth and *that* pixel as its source.

    Returns ``(depth, src_rows, src_cols, ok)``; ``ok`` is False where the window holds no finite depth.
    """
    R = depth_map.shape[0]
    d = depth_map[rows, cols].astype(np.float64)
    src_r, src_c = rows.copy(), cols.copy()
    if radius <= 0 or len(rows) == 0:
        return d, src_r, src_c, np.isfinite(d)
    off = np.arange(-radius, radius + 1)
    oi, oj = np.meshgrid(off, off, indexing="ij")
    # Window offsets nearest first (ties in row-major order): the first minimum is the nearest one.
    order = np.lexsort((oj.ravel(), oi.ravel(), oi.ravel() ** 2 + oj.ravel() ** 2))
    oi, oj = oi.ravel()[order], oj.ravel()[order]
    wr, wc = rows[:, None] + oi[None], cols[:, None] + oj[None]          # (n, K)
    inside = (wr >= 0) & (wr < R) & (wc >= 0) & (wc < R)
    vals = depth_map[np.clip(wr, 0, R - 1), np.clip(wc, 0, R - 1)].astype(np.float64)
    vals[~inside] = np.inf
    k = np.argmin(vals, axis=1)
    idx = np.arange(len(rows))
    dmin = vals[idx, k]
    with np.errstate(invalid="ignore"):
        snap = ~np.isfinite(d) | ((snap_rel > 0) & (d > dmin * (1.0 + snap_rel)))
    snap &= np.isfinite(dmin)
    d[snap] = dmin[snap]
    src_r[snap], src_c[snap] = wr[idx, k][snap], wc[idx, k][snap]
    return d, src_r, src_c, np.isfinite(d)


def line_depth_map(mask: np.ndarray, depth_map: np.ndarray, *, fill_radius: int = 1, snap_rel: float = 0.05
                   ) -> np.ndarray:
    """(R, R) depth each line pixel of ``mask`` is lifted with (as in :func:`lift_lines`), inf elsewhere."""
    out = np.full(depth_map.shape, np.inf, dtype=np.float32)
    rows, cols = np.nonzero(mask)
    d, _sr, _sc, ok = snap_depth(depth_map, rows, cols, int(fill_radius), float(snap_rel))
    out[rows[ok], cols[ok]] = d[ok]
    return out


def lift_lines(ink: np.ndarray, depth: np.ndarray, cameras: Sequence, *, threshold: float = 0.5,
               fill_radius: int = 1, snap_rel: float = 0.05, ray: str = "source", normals: bool = True,
               max_rel_jump: float = 0.05, return_pixels: bool = False):
    """Every line pixel of every view, unprojected with its depth into the normalised world frame.

    Args:
        ink: (V, 1, R, R) or (V, R, R) ink in [0, 1] (numpy or CPU tensor); line pixels are ``ink > threshold``.
        depth: (V, R, R) planar depth, ``inf`` = background.
        cameras: V cameras (shared res = R and fov).
        threshold: ink level of a line pixel.
        fill_radius: a line pixel on background (silhouette strokes are drawn half outside the
            surface) takes the smallest finite depth within the ``(2 fill_radius + 1)^2`` window
            around it (1 = 3x3, 2 = 5x5; nearest pixel first among equal depths); pixels with no
            finite depth in the window are dropped.
        snap_rel: a line pixel whose own depth exceeds the window minimum by more than
            ``snap_rel`` x depth (it sees the far side of a depth discontinuity, e.g. the body behind
            a leg's outline) is treated the same way; 0 = only background pixels.
        ray: ``"source"`` (default): a moved pixel is unprojected through the centre of the pixel
            its depth came from, so the point lies on the surface (at most ``fill_radius`` px from its
            stroke in its own view); ``"own"``: through its own pixel centre, so it projects back
            onto its stroke but floats off the surface, by a lot on grazing faces. Pixels that keep
            their own depth are unprojected exactly (lift then project returns the pixel centre).
        normals: estimate normals (:func:`pixel_normals`, at the pixel the depth came from); False
            gives zeros.
        max_rel_jump: see :func:`pixel_normals`.
        return_pixels: also return, per point, the row and col of its line pixel and of the pixel
            it was lifted with (the same unless the depth was moved, see ``snap_rel``).

    Returns:
        ``points (P, 3) float32, normals (P, 3) float32 (unit, or zeros where unreliable), view (P,) int32``
        (and ``rows, cols, src_rows, src_cols`` int32 with ``return_pixels``), views in order,
        pixels row-major within a view.
    """
    ink = np.asarray(ink, dtype=np.float32)
    if ink.ndim == 4:
        if ink.shape[1] != 1:
            raise ValueError(f"ink must be (V, 1, R, R) or (V, R, R), got {ink.shape}")
        ink = ink[:, 0]
    depth = np.asarray(depth, dtype=np.float32)
    if ink.ndim != 3 or depth.shape != ink.shape or len(cameras) != ink.shape[0]:
        raise ValueError(f"ink {ink.shape}, depth {depth.shape} and {len(cameras)} cameras disagree")
    if ray not in ("source", "own"):
        raise ValueError(f"ray must be 'source' or 'own', got {ray!r}")
    c2w, _w2c, focal, res = camera_arrays(cameras)
    if ink.shape[1:] != (res, res):
        raise ValueError(f"images are {ink.shape[1:]}, cameras have res {res}")
    pts, nrm, vid, rr, cc, srr, scc = [], [], [], [], [], [], []
    for k in range(ink.shape[0]):
        rows, cols = np.nonzero(ink[k] > threshold)
        d, sr, sc, ok = snap_depth(depth[k], rows, cols, int(fill_radius), float(snap_rel))
        rows, cols, d, sr, sc = rows[ok], cols[ok], d[ok], sr[ok], sc[ok]
        if ray == "source":
            pts.append(unproject_pixels(sr, sc, d, c2w[k], focal, res))
        else:
            pts.append(unproject_pixels(rows, cols, d, c2w[k], focal, res))
        if normals:
            nrm.append(pixel_normals(depth[k], sr, sc, c2w[k], focal, res, max_rel_jump=max_rel_jump))
        else:
            nrm.append(np.zeros((len(rows), 3)))
        vid.append(np.full(len(rows), k, dtype=np.int32))
        rr.append(rows.astype(np.int32))
        cc.append(cols.astype(np.int32))
        srr.append(sr.astype(np.int32))
        scc.append(sc.astype(np.int32))
    out = (np.concatenate(pts).astype(np.float32).reshape(-1, 3), np.concatenate(nrm).astype(np.float32).reshape(-1, 3),
           np.concatenate(vid))
    if return_pixels:
        return out + (np.concatenate(rr), np.concatenate(cc), np.concatenate(srr), np.concatenate(scc))
    return out
