"""Unit tests of the camera convention (pipeline/cameras.py): pure numpy / torch, no Blender."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pipeline.geometry.cameras import (Camera, apply_normalization, look_at_cam_to_world, make_camera, normalization,
                              novel_views, project, project_points, view_grid)

VIEWS = [(0.0, 0.0), (20.0, 45.0), (-35.0, 200.0), (60.0, 300.0), (89.0, 10.0)]


def _cams(res: int = 224) -> list[Camera]:
    return [make_camera(e, a, res=res) for e, a in VIEWS]


def test_origin_projects_to_image_centre():
    cams = _cams(res=224)
    uv, depth = project(torch.zeros(1, 3, dtype=torch.float64), cams)
    assert uv.shape == (len(cams), 1, 2) and depth.shape == (len(cams), 1)
    torch.testing.assert_close(uv[:, 0], torch.full((len(cams), 2), 112.0, dtype=torch.float64))
    torch.testing.assert_close(depth[:, 0], torch.full((len(cams),), 2.2, dtype=torch.float64))


def test_up_axis_projects_above_centre_and_right_axis_to_the_right():
    for cam in _cams():
        m = cam.cam_to_world()
        right, up = m[:3, 0], m[:3, 1]
        pts = torch.tensor(np.stack([0.3 * up, 0.3 * right]), dtype=torch.float64)
        uv, _ = project(pts, [cam])
        c = cam.res / 2
        assert uv[0, 0, 1] < c - 1 and abs(uv[0, 0, 0] - c) < 1e-9      # up -> smaller v (row), same column
        assert uv[0, 1, 0] > c + 1 and abs(uv[0, 1, 1] - c) < 1e-9      # right -> larger u (column)


def test_world_up_is_image_up_for_the_usual_views():
    # y-up world: the top of the unit sphere lands in the upper half of every non-polar view.
    for e, a in [(0, 0), (15, 90), (30, 222), (-20, 333)]:
        uv, _ = project(torch.tensor([[0.0, 0.8, 0.0]], dtype=torch.float64), [make_camera(e, a)])
        assert uv[0, 0, 1] < 112 - 10


def test_depth_is_distance_along_the_axis():
    for cam in _cams():
        fwd = -cam.cam_to_world()[:3, 2]
        eye = cam.eye
        ts = np.array([0.5, 1.0, 2.2, 3.7])
        pts = torch.tensor(eye[None] + ts[:, None] * fwd[None], dtype=torch.float64)
        uv, depth = project(pts, [cam])
        torch.testing.assert_close(depth[0], torch.tensor(ts, dtype=torch.float64))
        torch.testing.assert_close(uv[0], torch.full((4, 2), cam.res / 2, dtype=torch.float64))


def test_depth_is_planar_not_euclidean():
    cam = make_camera(10, 30)
    m = cam.cam_to_world()
    p = cam.eye - 2.0 * m[:3, 2] + 0.7 * m[:3, 0] - 0.4 * m[:3, 1]   # 2 units ahead, off axis
    _, depth = project(torch.tensor(p[None], dtype=torch.float64), [cam])
    assert abs(float(depth[0, 0]) - 2.0) < 1e-12


def test_pixel_convention_matches_intrinsics_and_fov():
    cam = make_camera(25, 140, res=100, fov_deg=50)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, size=(64, 3))
    uv, depth = project(torch.tensor(pts), [cam])
    pc = (cam.extrinsic_cv() @ np.c_[pts, np.ones(len(pts))].T)[:3]     # OpenCV camera frame
    pix = cam.intrinsics() @ pc
    np.testing.assert_allclose(uv[0].numpy(), (pix[:2] / pix[2]).T, atol=1e-9)
    np.testing.assert_allclose(depth[0].numpy(), pc[2], atol=1e-12)
    # A point at the top edge of the vertical field of view lands on v = 0.
    m = cam.cam_to_world()
    top = cam.eye - m[:3, 2] + math.tan(math.radians(25)) * m[:3, 1]
    uv, _ = project(torch.tensor(top[None]), [cam])
    np.testing.assert_allclose(uv[0, 0].numpy(), [50.0, 0.0], atol=1e-9)


def test_cam_to_world_is_a_rigid_look_at():
    for cam in _cams():
        m = cam.cam_to_world()
        np.testing.assert_allclose(m[:3, :3].T @ m[:3, :3], np.eye(3), atol=1e-12)
        assert np.linalg.det(m[:3, :3]) == pytest.approx(1.0)
        np.testing.assert_allclose(m[:3, 3], cam.eye)
        np.testing.assert_allclose(-m[:3, 2], -cam.eye / np.linalg.norm(cam.eye), atol=1e-12)  # looks at origin
        np.testing.assert_allclose(cam.world_to_cam() @ m, np.eye(4), atol=1e-12)
    # Straight down the up axis still gives a valid frame.
    m = look_at_cam_to_world([0.0, 3.0, 0.0])
    np.testing.assert_allclose(m[:3, :3].T @ m[:3, :3], np.eye(3), atol=1e-12)


def test_eye_formula_and_dict_round_trip():
    cam = make_camera(30, 90, radius=2.0)
    np.testing.assert_allclose(cam.eye, [0.0, 1.0, math.sqrt(3)], atol=1e-12)
    d = cam.to_dict()
    assert Camera.from_dict(d) == cam
    np.testing.assert_allclose(np.array(d["cam_to_world"]), cam.cam_to_world())


def test_view_grid_is_elevation_major():
    cams = view_grid()
    assert len(cams) == 150
    assert [c.elev for c in cams[:50]] == [0.0] * 50
    assert [c.elev for c in cams[50:100]] == [15.0] * 50
    assert [c.elev for c in cams[100:]] == [30.0] * 50
    np.testing.assert_allclose([c.azim for c in cams[:50]], np.arange(50) * 7.2)
    assert all(c.radius == 2.2 and c.fov_deg == 60.0 and c.res == 224 for c in cams)


def test_novel_views():
    cams = novel_views()
    assert len(cams) == 24
    assert sorted({c.elev for c in cams}) == [5.0, 20.0]
    np.testing.assert_allclose(sorted({c.azim for c in cams}), 15.0 + 30.0 * np.arange(12))
    assert all(c.res == 512 for c in cams)


def test_make_camera_rejects_bad_parameters():
    for kw in ({"radius": 0.9}, {"fov_deg": 0.0}, {"fov_deg": 180.0}, {"res": 4}):
        with pytest.raises(ValueError):
            make_camera(0, 0, **kw)


def test_project_rejects_mixed_cameras_and_bad_shapes():
    with pytest.raises(ValueError):
        project(torch.zeros(2, 3), [make_camera(0, 0, res=64), make_camera(0, 0, res=128)])
    with pytest.raises(ValueError):
        project(torch.zeros(2, 3), [])
    with pytest.raises(ValueError):
        project_points(torch.zeros(2, 5, 3), torch.eye(4).expand(3, 4, 4), 100.0, 64)


def test_project_batched_points_keep_their_shape():
    pts = torch.rand(7, 5, 3, dtype=torch.float64) - 0.5
    cams = _cams()[:3]
    uv, depth = project(pts, cams)
    assert uv.shape == (3, 7, 5, 2) and depth.shape == (3, 7, 5)
    uv1, _ = project(pts[2, 4:5], cams[1:2])
    torch.testing.assert_close(uv[1, 2, 4], uv1[0, 0])


def test_project_gradcheck():
    cams = _cams(res=64)[:3]
    pts = (0.6 * (torch.rand(6, 3, dtype=torch.float64) - 0.5)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: project(p, cams), (pts,), eps=1e-6, atol=1e-6)


def test_project_points_gradcheck_per_view_points():
    cams = _cams(res=32)[:2]
    w2c = torch.tensor(np.stack([c.world_to_cam() for c in cams]), dtype=torch.float64)
    pts = (0.5 * (torch.rand(2, 4, 3, dtype=torch.float64) - 0.5)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: project_points(p, w2c, cams[0].focal_px, 32), (pts,))


def test_normalization_unit_sphere_and_bbox_centre():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(500, 3)) * np.array([3.0, 0.5, 1.5]) + np.array([10.0, -4.0, 2.0])
    center, scale = normalization(v)
    np.testing.assert_allclose(center, 0.5 * (v.min(0) + v.max(0)))
    n = apply_normalization(v, center, scale)
    assert np.linalg.norm(n, axis=1).max() == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(0.5 * (n.min(0) + n.max(0)), 0.0, atol=1e-12)
    np.testing.assert_allclose(n * scale + center, v, atol=1e-9)


def test_normalization_rejects_degenerate_input():
    with pytest.raises(ValueError):
        normalization(np.zeros((4, 3)))
    with pytest.raises(ValueError):
        normalization(np.zeros((0, 3)))
    with pytest.raises(ValueError):
        normalization(np.zeros((4, 2)))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_project_without_gradients_gives_the_differentiable_projection(dtype):
    """Without gradients project multiplies the points by all the views' rotations at once; with them it runs the
    differentiable per-view core: the same pixels and depths (and the gradients flow only through the core)."""
    cams = view_grid(5, 24, (-10.0, 40.0), 2.2, 60.0, 224)
    pts = (torch.rand(7, 33, 3, generator=torch.Generator().manual_seed(1)) - 0.5).to(dtype)
    with torch.no_grad():
        uv0, d0 = project(pts, cams)
    grad_pts = pts.clone().requires_grad_(True)
    uv1, d1 = project(grad_pts, cams)
    assert uv1.requires_grad and uv0.shape == uv1.shape == (120, 7, 33, 2) and d0.shape == (120, 7, 33)
    tol = 1e-4 if dtype == torch.float32 else 1e-9
    assert torch.allclose(uv0, uv1.detach(), atol=tol, rtol=0) and torch.allclose(d0, d1.detach(), atol=tol, rtol=0)
    uv2, _ = project(pts, cams)                   # no gradient wanted: the same fast path, grad mode on
    assert not uv2.requires_grad and torch.allclose(uv2, uv0, atol=0, rtol=0)
