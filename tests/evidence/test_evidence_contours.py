"""The mesh's exact contour generators (pipeline.evidence.contours) against the analytic ones of a sphere
and a cylinder."""

import numpy as np
import pytest
import trimesh

from pipeline.evidence.chains import bezier_points
from pipeline.evidence.contours import contour_generator, mesh_contour_curves, smoothed_vertex_normals


@pytest.fixture(scope="module")
def sphere():
    return trimesh.creation.icosphere(subdivisions=4, radius=0.8)


def test_sphere_contour_is_the_analytic_circle(sphere):
    # From an eye at distance D on the x axis, p . (p - e) = 0 on |p| = r is the circle x = r^2 / D,
    # radius sqrt(r^2 - x^2): one closed loop.
    r, D = 0.8, 2.2
    normals = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    polys = contour_generator(sphere, normals, np.array([D, 0.0, 0.0]))
    assert len(polys) == 1
    p = polys[0]
    x0 = r * r / D
    assert np.abs(p[:, 0] - x0).max() < 0.01
    assert np.abs(np.linalg.norm(p[:, 1:], axis=1) - np.sqrt(r * r - x0 * x0)).max() < 0.01
    length = np.linalg.norm(np.diff(p, axis=0), axis=1).sum()
    assert length == pytest.approx(2 * np.pi * np.sqrt(r * r - x0 * x0), rel=0.03)


def test_cylinder_contour_is_two_lines_from_the_side():
    # A long capped cylinder along z seen from the side (eye on the x axis, far away): the contour generators
    # run along z at y = +-R (the lines a hidden-line render draws), and cross the caps.
    R, H = 0.3, 1.6
    cyl = trimesh.creation.cylinder(radius=R, height=H, sections=96)
    cyl = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(cyl.vertices, cyl.faces, 0.03))
    curves = mesh_contour_curves(cyl.vertices, cyl.faces, [np.array([50.0, 0.0, 0.0])], normal_smoothing=0,
                                 min_length=0.5).numpy()
    assert len(curves) >= 2
    along = [c for c in curves if abs(c[3, 2] - c[0, 2]) > 0.5 * H]
    assert len(along) >= 2
    for c in along:
        s = bezier_points(c, 32)
        inner = s[np.abs(s[:, 2]) < 0.6 * H / 2]  # away from the caps, where the smooth normals bend
        assert np.abs(np.abs(inner[:, 1]) - R).max() < 0.02
        assert np.abs(inner[:, 0]).max() < 0.03
    assert {np.sign(bezier_points(c, 32)[16, 1]) for c in along} == {-1.0, 1.0}


def test_curves_lie_on_the_contours_and_are_not_repeated(sphere):
    eye = np.array([0.0, 0.0, 2.2])
    one = mesh_contour_curves(sphere.vertices, sphere.faces, [eye], normal_smoothing=0, fit_tol=0.01).numpy()
    assert len(one) >= 2
    s = np.stack([bezier_points(c, 32) for c in one])
    z0 = 0.64 / 2.2
    assert np.abs(s[..., 2] - z0).max() < 0.02
    assert np.abs(np.linalg.norm(s, axis=-1) - 0.8).max() < 0.02
    # the same contour from the same eye twice: every piece of the second is suppressed as drawn already
    twice = mesh_contour_curves(sphere.vertices, sphere.faces, [eye, eye], normal_smoothing=0, fit_tol=0.01)
    assert len(twice) == len(one)
    # a second eye adds its own circle; the budget caps the count
    two = mesh_contour_curves(sphere.vertices, sphere.faces, [eye, np.array([2.2, 0.0, 0.0])], normal_smoothing=0,
                              fit_tol=0.01)
    assert len(two) > len(one)
    assert len(mesh_contour_curves(sphere.vertices, sphere.faces, [eye], 1, normal_smoothing=0)) == 1
    assert len(mesh_contour_curves(sphere.vertices, sphere.faces, [])) == 0


def test_normal_smoothing_removes_noise_loops(sphere):
    # Radial noise breaks the contour into many little loops; smoothed normals bring back a few long pieces.
    rng = np.random.default_rng(0)
    v = sphere.vertices * (1 + 0.01 * rng.standard_normal((len(sphere.vertices), 1)))
    noisy = trimesh.Trimesh(v, sphere.faces, process=False)
    eye = np.array([2.2, 0.0, 0.0])
    raw = contour_generator(noisy, smoothed_vertex_normals(noisy, 0), eye)
    smooth = contour_generator(noisy, smoothed_vertex_normals(noisy, 5), eye)
    assert len(smooth) < len(raw)
    longest = max(np.linalg.norm(np.diff(p, axis=0), axis=1).sum() for p in smooth)
    assert longest > 0.8 * 2 * np.pi * np.sqrt(0.64 - (0.64 / 2.2) ** 2)


def _split(mesh):
    """Every triangle with its own three vertices (as an OBJ with UV seams everywhere)."""
    return trimesh.Trimesh(mesh.vertices[mesh.faces].reshape(-1, 3), np.arange(3 * len(mesh.faces)).reshape(-1, 3),
                           process=False)


def test_seams_are_welded_and_creases_kept(sphere):
    from pipeline.evidence.contours import weld_seams

    split = _split(sphere)
    welded = weld_seams(split)
    assert len(np.unique(welded.faces)) == len(sphere.vertices)
    eye = np.array([2.2, 0.0, 0.0])
    # split, each vertex has its face's normal and no triangle changes sign: no contour; welded, one loop
    assert contour_generator(split, smoothed_vertex_normals(split, 0), eye) == []
    assert len(contour_generator(welded, smoothed_vertex_normals(welded, 0), eye)) == 1
    # the split sphere's pieces are the sphere's: on the circle x = r^2 / D, as long in all
    pieces = [mesh_contour_curves(m.vertices, m.faces, [eye], normal_smoothing=0).numpy() for m in (sphere, split)]
    assert len(pieces[1]) == len(pieces[0])
    s = [np.stack([bezier_points(c, 32) for c in p]) for p in pieces]
    assert np.abs(s[1][..., 0] - 0.64 / 2.2).max() < 0.02
    total = [np.linalg.norm(np.diff(x, axis=1), axis=-1).sum() for x in s]
    assert total[1] == pytest.approx(total[0], rel=0.02)
    # a box split per face: the two triangles of a face join (4 corners per face), the creases stay split
    box = weld_seams(_split(trimesh.creation.box()))
    assert len(np.unique(box.faces)) == 24
    normals = box.face_normals
    for v in np.unique(box.faces):
        n = normals[np.any(box.faces == v, axis=1)]
        assert np.abs(n - n[0]).max() < 1e-9
