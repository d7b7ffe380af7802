"""Salience of colour edges (pipeline/mesh/salience.py) on a flat textured square, against the obvious
computation: the samples carry the texel their UV falls in; the contrast of a step is its height, of a smooth ramp
about its slope times the radius, of texel noise about nothing; a UV seam is no edge on the surface."""

import numpy as np
import pytest

from pipeline.mesh.salience import SALIENCE_RADIUS, edge_contrast, surface_colour_samples


def _square(n: int = 40):
    """A flat square [-1, 1]^2 in the plane z = 0 as an n x n grid of quads, UVs = (x + 1) / 2, (y + 1) / 2."""
    t = np.linspace(-1.0, 1.0, n + 1)
    X, Y = np.meshgrid(t, t)
    V = np.stack([X, Y, np.zeros_like(X)], -1).reshape(-1, 3)
    uv = np.stack([(X + 1) / 2, (Y + 1) / 2], -1).reshape(-1, 2)
    F = []
    for i in range(n):
        for j in range(n):
            a, b, c, d = i * (n + 1) + j, i * (n + 1) + j + 1, (i + 1) * (n + 1) + j, (i + 1) * (n + 1) + j + 1
            F += [[a, b, d], [a, d, c]]
    return V, np.asarray(F), uv


def test_samples_carry_the_texel_of_their_uv_times_the_vertex_colours():
    V, F, uv = _square(8)
    img = np.zeros((64, 64, 3))
    img[:, 32:] = (0.8, 0.4, 0.2)                        # the right half of the texture (u > 0.5)
    colors = np.full((len(V), 3), 0.5)
    pts, rgb = surface_colour_samples(V, F, uv, img, colors, seed=3)
    assert len(pts) >= 20_000 and np.abs(pts[:, 2]).max() == 0.0
    right = pts[:, 0] > 0.01
    left = pts[:, 0] < -0.01
    np.testing.assert_allclose(rgb[right], np.tile([0.4, 0.2, 0.1], (right.sum(), 1)))
    np.testing.assert_allclose(rgb[left], 0.0)
    again = surface_colour_samples(V, F, uv, img, colors, seed=3)
    assert np.array_equal(again[0], pts)                  # seeded
    plain = surface_colour_samples(V, F, None, None, None)[1]
    assert np.all(plain == 1.0)


def _contrast_of(img, x: float = 0.0):
    V, F, uv = _square()
    pts, rgb = surface_colour_samples(V, F, uv, img, None, seed=0)
    probe = np.array([[x, y, 0.0] for y in np.linspace(-0.5, 0.5, 11)])
    return edge_contrast(probe, pts, rgb)


def test_a_step_differs_by_its_height_a_ramp_and_noise_by_little():
    W = 512
    step = np.ones((W, W, 3))
    step[:, W // 2:] = (0.2, 0.7, 0.9)
    c = _contrast_of(step)
    assert (c <= 0.8 + 1e-9).all() and c.min() > 0.6      # the largest channel step, 1 - 0.2 (8 directions: ~11 deg off)
    u = (np.arange(W) + 0.5) / W
    ramp = np.repeat(np.repeat(u[None, :, None], W, 0), 3, 2)   # 0 -> 1 across the whole square (2 units)
    # the half-disc means of a ramp of slope s differ by s * 8 r / (3 pi): 0.5 * 8 * 0.02 / (3 pi) = 0.017
    expected = 0.5 * 8 * SALIENCE_RADIUS / (3 * np.pi)
    assert np.median(_contrast_of(ramp)) == pytest.approx(expected, abs=0.01) and _contrast_of(ramp).max() < 0.06
    rng = np.random.default_rng(0)
    noise = np.clip(0.5 + 0.15 * rng.standard_normal((W, W, 1)), 0, 1).repeat(3, 2)
    from pipeline.config.schema import StageConfig

    assert _contrast_of(noise).max() < StageConfig().texture_min_contrast   # grain averages out in each half


def test_a_thin_dark_line_keeps_much_of_its_contrast():
    W = 1024
    img = np.ones((W, W, 3))
    half = int(0.005 / 2 * W / 2)                         # a line 0.01 wide on the square (2 units across W texels)
    img[:, W // 2 - half: W // 2 + half + 1] = 0.1
    c = _contrast_of(img, x=0.005)                        # its border
    assert c.min() > 0.2 and np.median(c) > 0.3          # about 4 w h / (pi r) = 0.5 of its 0.9


def test_no_sample_near_a_point_is_no_contrast():
    V, F, uv = _square(4)
    pts, rgb = surface_colour_samples(V, F, uv, np.ones((8, 8, 3)), None)
    assert edge_contrast(np.array([[5.0, 5.0, 5.0]]), pts, rgb)[0] == 0.0
    assert len(edge_contrast(np.zeros((0, 3)), pts, rgb)) == 0
