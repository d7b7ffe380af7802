"""The continuous ceiling's line map (benchmarks/ceiling.py): where a mesh's surface lies on its lines."""

import numpy as np
import torch

from benchmarks.ceiling import lineness, region_coverage
from pipeline.geometry.cameras import make_camera, project
from pipeline.geometry.curves import evaluate
from pipeline.losses.precision import line_distances

RES = 96


def _segment(y: float) -> torch.Tensor:
    """(1, 4, 3) a straight horizontal Bezier at height y through the origin, facing the azimuth-90 camera."""
    xs = torch.linspace(-0.6, 0.6, 4, dtype=torch.float64)
    return torch.stack([xs, torch.full_like(xs, y), torch.zeros_like(xs)], -1)[None]


def _line_ink(cam, curve: torch.Tensor) -> np.ndarray:
    """(1, R, R) ink of a one-pixel horizontal line through the projection of the horizontal ``curve``."""
    uv, _ = project(evaluate(curve, 16), [cam])
    ink = np.zeros((1, RES, RES), np.float32)
    ink[0, int(round(float(uv[0, 0, :, 1].mean()))), :] = 1.0
    return ink


def test_lineness_counts_the_views_near_a_line():
    cams = [make_camera(0.0, 90.0, res=RES), make_camera(0.0, 90.0, res=RES)]
    c = _segment(0.1)
    on = _line_ink(cams[0], c)
    dist = line_distances(np.concatenate([on, np.zeros_like(on)]))  # view 2 has no line: distance inf
    pts = evaluate(c, 5)[0].numpy()
    far = pts + np.array([0.0, 0.3, 0.0])                            # ~11 px above the line
    assert np.allclose(lineness(pts, cams, dist, 4.0), 0.5)
    assert np.allclose(lineness(far, cams, dist, 4.0), 0.0)


def test_region_coverage_against_the_closed_form():
    """Samples on the unit segment [0, 1] of the x axis, the region x <= 0.5: the squared distance to it is
    (x - 0.5)^2 on the other half, mean 1/24 over the segment."""
    x = np.linspace(0.0, 1.0, 20001)
    surface = np.stack([x, 0 * x, 0 * x], -1)
    got = region_coverage(surface, (x <= 0.5).astype(float), [1.0])
    assert abs(got["share_1"] - 0.5) < 1e-3 and abs(got["coverage_1"] - 1 / 24) < 1e-4
