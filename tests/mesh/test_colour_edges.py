"""The colour edges' Canny in strips (pipeline/mesh/colour_edges.py) against scikit-image's ``canny`` on the whole
image, and a uint8 texture (as ``clean_appearance`` reads it) against the same texture as floats in [0, 1]."""

import numpy as np
import pytest
from scipy.ndimage import binary_erosion, gaussian_filter

import pipeline.mesh.colour_edges as ce
from pipeline.mesh.colour_edges import CHART_MARGIN, EDGE_HIGH, EDGE_LOW, texture_edge_points


def _texture(h: int, w: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(h, w, 3) uint8 blobs with noise and an (h, w) covered mask of irregular charts."""
    rng = np.random.default_rng(seed)
    img = (gaussian_filter(rng.random((h, w, 3)), (3, 3, 0)) * 765 - 250).clip(0, 255).astype(np.uint8)
    covered = gaussian_filter(rng.random((h, w)), 6) > 0.5
    covered[:30] = True                                   # charts touching the image's top and bottom rows
    covered[-4:] = True
    return img, covered


def _whole_image_edges(img: np.ndarray, covered: np.ndarray) -> np.ndarray:
    """The definition: canny of luminance and each channel of the float image, on the whole image at once."""
    from skimage.feature import canny

    x = img.astype(np.float64) / 255.0
    sigma = 2.0 * max(covered.shape) / 1024.0
    out = np.zeros(covered.shape, bool)
    for ch in (0.299 * x[..., 0] + 0.587 * x[..., 1] + 0.114 * x[..., 2], x[..., 0], x[..., 1], x[..., 2]):
        out |= canny(ch, sigma=sigma, low_threshold=EDGE_LOW, high_threshold=EDGE_HIGH, mask=covered)
    r = int(CHART_MARGIN)
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
    inner = binary_erosion(np.pad(covered, 1), structure=dy * dy + dx * dx <= CHART_MARGIN ** 2, border_value=0)
    return out & inner[1:-1, 1:-1]


@pytest.mark.parametrize("rows", [512, 40, 7])
def test_the_strips_give_canny_of_the_whole_image(monkeypatch, rows):
    img, covered = _texture(1100, 180)                    # sigma 2.1 px: a halo of 12 rows, strips under and over it
    monkeypatch.setattr(ce, "_STRIP_ROWS", rows)
    want = _whole_image_edges(img, covered)
    assert want.sum() > 1000
    assert np.array_equal(ce._image_edges(img, covered), want)
    assert np.array_equal(ce._image_edges(img.astype(np.float64) / 255.0, covered), want)


def test_a_uint8_texture_reads_as_the_same_floats():
    n = 8
    g = np.linspace(-0.5, 0.5, n + 1)
    X, Y = np.meshgrid(g, g)
    V = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], axis=1)
    idx = np.arange(len(V)).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    img, _ = _texture(160, 160, seed=2)
    colors = np.random.default_rng(0).random((len(V), 3))
    u8 = texture_edge_points(V, F, V[:, :2] + 0.5, img, colors)
    f64 = texture_edge_points(V, F, V[:, :2] + 0.5, img.astype(np.float64) / 255.0, colors)
    assert len(u8) > 50 and np.array_equal(u8, f64)
    from pipeline.mesh.salience import surface_colour_samples

    s8 = surface_colour_samples(V, F, V[:, :2] + 0.5, img, colors, seed=1)
    sf = surface_colour_samples(V, F, V[:, :2] + 0.5, img.astype(np.float64) / 255.0, colors, seed=1)
    assert np.array_equal(s8[0], sf[0]) and np.array_equal(s8[1], sf[1])
