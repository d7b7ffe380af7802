"""Soft line precision and recall (pipeline/losses/precision.py) against the metrics they stand in for."""

import numpy as np
import torch

from pipeline.losses.precision import line_distances, soft_line_precision, soft_line_recall
from pipeline.evaluate.lines import line_precision_recall
from pipeline.geometry.cameras import make_camera, project
from pipeline.geometry.curves import evaluate
from pipeline.render.curves import render_curves

RES = 96


def _segment(y: float) -> torch.Tensor:
    """(1, 4, 3) a straight horizontal Bezier at height y through the origin, facing the azimuth-90 camera, control points evenly spaced."""
    xs = torch.linspace(-0.6, 0.6, 4, dtype=torch.float64)
    return torch.stack([xs, torch.full_like(xs, y), torch.zeros_like(xs)], -1)[None]


def _line_ink(cam, curve: torch.Tensor, shift_px: float) -> tuple[np.ndarray, float]:
    """(1, R, R) ink of a one-pixel horizontal line about shift_px below the projection of the horizontal
    ``curve``, and its exact distance in pixels from the projected curve."""
    uv, _ = project(evaluate(curve, 16), [cam])
    v = float(uv[0, 0, :, 1].mean())
    row = int(round(v + shift_px))
    ink = np.zeros((1, RES, RES), np.float32)
    ink[0, row, :] = 1.0
    return ink, abs(row - v)


def test_soft_precision_steps_at_the_tolerance():
    cam = make_camera(0.0, 90.0, res=RES)
    c = _segment(0.1)
    for shift in (0.0, 3.0, 4.0, 5.0, 10.0):
        ink, d = _line_ink(cam, c, shift)
        got = float(soft_line_precision(c, [cam], line_distances(ink), tol_px=4.0, temp_px=0.3))
        assert abs(got - 1.0 / (1.0 + np.exp(-(4.0 - d) / 0.3))) < 0.02, (shift, d, got)
    assert float(soft_line_precision(c, [cam], line_distances(_line_ink(cam, c, 10.0)[0]), tol_px=4.0,
                                temp_px=0.3)) < 1e-6  # far off a line: nothing


def test_soft_precision_agrees_with_the_metric_on_a_half_drawn_stroke():
    """A stroke whose left half lies on the line and whose right half bends away: the soft precision and the
    metric's pixel precision of the rendered stroke agree."""
    cam = make_camera(0.0, 90.0, res=RES)
    c = _segment(0.0)
    ink, _ = _line_ink(cam, c, 0.0)
    ink[0, :, RES // 2:] = 0.0      # the line only under the left half of the stroke
    soft = float(soft_line_precision(c, [cam], line_distances(ink), tol_px=4.0, temp_px=0.3))
    drawn = render_curves(c.float(), [cam], width_at_512=12.0)[0, 0].numpy() > 0.5
    hard, _ = line_precision_recall(drawn, ink[0] > 0.5, 4.0)
    assert abs(soft - hard) < 0.1 and 0.3 < soft < 0.7


def test_soft_precision_gradcheck():
    cam = make_camera(15.0, 30.0, res=RES)
    yy, xx = np.mgrid[0:RES, 0:RES]
    dist = torch.tensor(((xx - 40.0) ** 2 / 50.0 + 0.5 * np.abs(yy - 50.0)), dtype=torch.float64)[None, None]
    c = (_segment(0.05) + 0.01 * torch.randn(1, 4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
         ).requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda x: soft_line_precision(x, [cam], dist, tol_px=6.0, temp_px=2.0, n=12), (c,), eps=1e-6, atol=1e-4)


def test_soft_recall_counts_the_line_pixels_near_the_curve():
    """Line pixels on the projected stroke score 1, pixels 10 px off it 0, a half-and-half set one half; the
    metric's recall of the rendered stroke against the same pixels agrees."""
    cam = make_camera(0.0, 90.0, res=RES)
    c = _segment(0.0)
    ink, _ = _line_ink(cam, c, 0.0)
    on = torch.tensor(np.argwhere(ink[0] > 0.5)[:, ::-1].copy(), dtype=torch.float32)
    on = on[(on[:, 0] > 30) & (on[:, 0] < 66)]                      # the part of the row the stroke covers
    off = on + torch.tensor([0.0, 10.0])
    r = {k: float(soft_line_recall(c, [cam], [px], tol_px=4.0, temp_px=0.3))
         for k, px in (("on", on), ("off", off), ("both", torch.cat([on, off])))}
    assert r["on"] > 0.99 and r["off"] < 1e-6 and abs(r["both"] - 0.5) < 0.01
    target = np.zeros((RES, RES), bool)
    target[on[:, 1].long(), on[:, 0].long()] = True
    target[off[:, 1].long(), off[:, 0].long()] = True
    drawn = render_curves(c.float(), [cam], width_at_512=12.0)[0, 0].numpy() > 0.5
    assert abs(line_precision_recall(drawn, target, 4.0)[1] - r["both"]) < 0.02
    assert float(soft_line_recall(c, [cam], [torch.zeros(0, 2)], tol_px=4.0, temp_px=0.3)) == 1.0


def test_soft_recall_gradcheck():
    cam = make_camera(15.0, 30.0, res=RES)
    px = torch.tensor([[40.0, 50.0], [44.0, 47.0], [52.0, 45.0]], dtype=torch.float64)
    c = (_segment(0.05) + 0.01 * torch.randn(1, 4, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
         ).requires_grad_(True)
    assert torch.autograd.gradcheck(
        lambda x: soft_line_recall(x, [cam], [px], tol_px=6.0, temp_px=3.0, n=12), (c,), eps=1e-6, atol=1e-4)
