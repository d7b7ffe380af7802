"""Lifting line pixels to 3D (pipeline.evidence.lift): the exact inverse of cameras.project."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.evidence.lift import camera_arrays, lift_lines, pixel_normals, project_np, unproject
from pipeline.geometry.cameras import make_camera, project

RES = 64


def plane_depth(cam, normal, offset):
    """Analytic planar depth map of the plane n.x = offset seen by ``cam`` (inf where missed / behind)."""
    c2w, _w2c, f, res = camera_arrays([cam])
    j, i = np.meshgrid(np.arange(res), np.arange(res))
    u, v = j + 0.5, i + 0.5
    dirs_cam = np.stack([(u - res / 2) / f, -(v - res / 2) / f, -np.ones_like(u)], -1)   # planar depth 1
    dirs = dirs_cam @ c2w[0, :3, :3].T
    o = c2w[0, :3, 3]
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    s = (offset - o @ n) / (dirs @ n)
    return np.where(s > 0, s, np.inf).astype(np.float32), n


def bumpy_depth(cam):
    """A smooth non-planar depth map: 2.2 + a bump, background in one corner."""
    j, i = np.meshgrid(np.arange(RES), np.arange(RES))
    d = 2.0 + 0.2 * np.exp(-((i - 30) ** 2 + (j - 20) ** 2) / 150.0) + 0.002 * i
    d[:10, -10:] = np.inf
    return d.astype(np.float32)


def test_unproject_inverts_project():
    cams = [make_camera(20.0, 35.0, res=RES), make_camera(-10.0, 200.0, res=RES)]
    c2w, w2c, f, res = camera_arrays(cams)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, size=(50, 3))
    uv_t, d_t = project(torch.as_tensor(pts), cams)
    for k in range(2):
        uv, d = project_np(pts, w2c[k], f, res)
        assert np.allclose(uv, uv_t[k].numpy(), atol=1e-9) and np.allclose(d, d_t[k].numpy(), atol=1e-12)
        assert np.allclose(unproject(uv, d, c2w[k], f, res), pts, atol=1e-9)


def test_lift_then_project_returns_the_pixel():
    cams = [make_camera(20.0, 35.0, res=RES), make_camera(-10.0, 200.0, res=RES)]
    depth = np.stack([bumpy_depth(c) for c in cams])
    rng = np.random.default_rng(1)
    ink = (rng.random((2, 1, RES, RES)) > 0.9).astype(np.float32)
    ink[:, :, :10, -10:] = 0.0                       # no line pixels on background here
    pts, nrm, view, rows, cols, sr, sc = lift_lines(ink, depth, cams, return_pixels=True)
    assert pts.dtype == np.float32 and pts.shape == nrm.shape == (len(view), 3)
    assert len(view) == int((ink > 0.5).sum())
    assert (rows == sr).all() and (cols == sc).all()  # smooth depth: no pixel was moved
    uv, d = project(torch.as_tensor(pts, dtype=torch.float64), cams)
    for k in range(2):
        m = view == k
        got = uv[k].numpy()[m]
        assert np.abs(got[:, 0] - (cols[m] + 0.5)).max() < 1e-3
        assert np.abs(got[:, 1] - (rows[m] + 0.5)).max() < 1e-3
        assert np.allclose(d[k].numpy()[m], depth[k][rows[m], cols[m]], rtol=1e-5)
    # (V, R, R) ink works the same.
    pts2, _, view2 = lift_lines(ink[:, 0], depth, cams)
    assert np.array_equal(pts2, pts) and np.array_equal(view2, view)


def test_background_line_pixels_take_the_nearest_surface_depth():
    cam = make_camera(0.0, 0.0, res=RES)
    depth = np.full((RES, RES), np.inf, dtype=np.float32)
    depth[:, :32] = 2.0                               # surface on the left half
    depth[20, 31] = 1.9                               # a nearer pixel at the edge
    ink = np.zeros((1, RES, RES), dtype=np.float32)
    ink[0, 20, 32] = 1.0                              # just outside the surface: 3x3 holds 2.0 and 1.9
    ink[0, 40, 33] = 1.0                              # two pixels out: only 5x5 reaches the surface
    ink[0, 5, 60] = 1.0                               # far from any surface: dropped
    pts, _, _, rows, cols, sr, sc = lift_lines(ink, depth[None], [cam], fill_radius=1, return_pixels=True)
    assert rows.tolist() == [20] and (sr[0], sc[0]) == (20, 31)
    uv, d = project(torch.as_tensor(pts, dtype=torch.float64), [cam])
    assert abs(d[0, 0].item() - 1.9) < 1e-5         # smallest depth of the window
    assert np.abs(uv[0, 0].numpy() - [31.5, 20.5]).max() < 1e-3   # on the surface pixel it came from
    pts, *_ = lift_lines(ink, depth[None], [cam], fill_radius=2)
    assert len(pts) == 2
    # "own" ray: the point projects back onto its own pixel, at the borrowed depth.
    pts, *_ = lift_lines(ink, depth[None], [cam], fill_radius=1, ray="own")
    uv, d = project(torch.as_tensor(pts, dtype=torch.float64), [cam])
    assert np.abs(uv[0, 0].numpy() - [32.5, 20.5]).max() < 1e-3 and abs(d[0, 0].item() - 1.9) < 1e-5


def test_line_on_the_far_side_of_a_discontinuity_snaps_to_the_near_side():
    cam = make_camera(0.0, 0.0, res=RES)
    depth = np.full((RES, RES), 3.0, dtype=np.float32)
    depth[:, :32] = 2.0                               # a near plate in front of a far wall
    ink = np.zeros((1, RES, RES), dtype=np.float32)
    ink[0, 10, 32] = 1.0                              # the outline's stroke pixel on the wall
    _, _, _, rows, cols, sr, sc = lift_lines(ink, depth[None], [cam], return_pixels=True)
    assert (sr[0], sc[0]) == (10, 31)
    _, _, _, rows, cols, sr, sc = lift_lines(ink, depth[None], [cam], snap_rel=0.0, return_pixels=True)
    assert (sr[0], sc[0]) == (10, 32)


def test_normals_of_a_plane():
    cam = make_camera(25.0, 40.0, res=RES)
    # A plane through the origin, 40 degrees off facing the camera: fills the image, no grazing part.
    depth, n = plane_depth(cam, normal=cam.eye / 2.2 + np.array([0.5, -0.6, 0.2]), offset=0.0)
    assert np.isfinite(depth).all()
    c2w, _, f, res = camera_arrays([cam])
    rows, cols = np.nonzero(np.isfinite(depth))
    got = pixel_normals(depth, rows, cols, c2w[0], f, res)
    facing = n if n @ c2w[0, :3, 3] > 0 else -n      # the side the camera is on
    ok = np.abs(got).sum(1) > 0
    assert ok.all()                                    # borders use one-sided differences
    assert np.abs(got[ok] - facing).max() < 1e-3
    # Background and discontinuities give zeros.
    depth2 = depth.copy()
    depth2[:, 30:] += 1.0
    got2 = pixel_normals(depth2, np.array([10, 10]), np.array([29, 40]), c2w[0], f, res)
    assert np.abs(got2[0] - facing).max() < 1e-3      # one-sided difference on the good side
    bg = pixel_normals(np.full((RES, RES), np.inf, np.float32), np.array([5]), np.array([5]), c2w[0], f, res)
    assert (bg == 0).all()


def test_bad_shapes_raise():
    cams = [make_camera(0.0, 0.0, res=RES)]
    with pytest.raises(ValueError):
        lift_lines(np.zeros((1, 2, RES, RES)), np.zeros((1, RES, RES)), cams)
    with pytest.raises(ValueError):
        lift_lines(np.zeros((1, RES, RES)), np.zeros((1, RES, RES)), cams * 2)
    with pytest.raises(ValueError):
        lift_lines(np.zeros((1, RES, RES)), np.zeros((1, RES, RES)), cams, ray="middle")
