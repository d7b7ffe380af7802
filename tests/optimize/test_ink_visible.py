"""Visible-only ink (:func:`pipeline.optimize.ink.stroke_footprints` with depth maps): a stroke's ink is what the
surface does not hide of it, checked against the ink of the visible piece drawn on its own."""

from __future__ import annotations

import numpy as np
import torch

from pipeline.geometry.cameras import make_camera
from pipeline.optimize.ink import ink_table, seen_samples, stroke_footprints
from pipeline.render.targets import RenderSet

RES = 64


def _line(cam, a: float, b: float) -> torch.Tensor:
    """A straight cubic (1, 4, 3) along the camera's right axis from ``a`` to ``b`` (world units, through the
    origin the camera looks at), its control points evenly spaced (uniform speed)."""
    right = np.asarray(cam.cam_to_world())[:3, 0]
    ctrl = np.stack([right * (a + (b - a) * k / 3.0) for k in range(4)])
    return torch.tensor(ctrl[None], dtype=torch.float32)


def _pixels(fp) -> set[int]:
    cand, view, pix, value = fp
    return set(pix[value > 0.5].tolist())


def test_unhidden_curves_draw_as_without_depth():
    cams = [make_camera(e, a, 2.2, 50.0, RES) for e in (0.0, 25.0) for a in (0.0, 100.0, 230.0)]
    curves = torch.randn(6, 4, 3, generator=torch.Generator().manual_seed(1)) * 0.3
    plain = stroke_footprints(curves, cams, width=2.0)
    open_sky = stroke_footprints(curves, cams, width=2.0, depth=np.full((len(cams), RES, RES), np.inf, np.float32))
    assert all(np.array_equal(x, y) for x, y in zip(plain, open_sky))
    assert len(plain[0]) > 0


def test_a_wall_in_front_hides_the_stroke_behind_it():
    cam = make_camera(0.0, 0.0, 2.2, 50.0, RES)
    curve = _line(cam, -0.6, 0.6)
    depth = np.full((1, RES, RES), np.inf, np.float32)
    depth[0, :, : RES // 2] = 1.5                   # a wall in front of the stroke (at 2.2) over the left half
    seen = _pixels(stroke_footprints(curve, [cam], width=2.0, depth=depth))
    whole = _pixels(stroke_footprints(curve, [cam], width=2.0))
    alone = _pixels(stroke_footprints(_line(cam, 0.0, 0.6), [cam], width=2.0))   # the visible piece on its own
    cols = lambda s: np.array(sorted(s)) % RES
    assert cols(whole).min() < RES // 4 and cols(seen).min() >= RES // 2 - 3
    # the same pixels as the visible piece drawn alone, but for the few around the cut (one sample step, 2 px)
    differ = np.array(sorted(seen ^ alone)) % RES
    assert len(seen) > 20 and np.all(np.abs(differ - RES // 2) <= 3)
    depth[:] = 1.5                                 # a wall over the whole view: nothing is seen
    assert len(_pixels(stroke_footprints(curve, [cam], width=2.0, depth=depth))) == 0


def test_seen_samples_at_a_silhouette_and_behind_the_camera():
    far = np.full((1, 8, 8), 1.0, np.float32)
    far[0, :, 4:] = np.inf
    uv = np.array([[[1.5, 1.5], [6.5, 1.5], [1.5, 1.5], [-3.0, 2.0]]])
    depth = np.array([[1.02, 5.0, 2.0, 5.0]])
    # on the surface (within the tolerance), over the background, behind the surface, outside the image
    assert seen_samples(uv, depth, np.array([0]), far).tolist() == [[True, True, False, True]]
    assert not seen_samples(uv, -depth, np.array([0]), far).any()


def test_ink_table_scores_only_the_visible_part_and_render_sets_say_when():
    cam = make_camera(0.0, 0.0, 2.2, 50.0, RES)
    curve = _line(cam, -0.6, 0.6)
    depth = np.full((1, RES, RES), np.inf, np.float32)
    depth[0, :, : RES // 2] = 1.5
    lines = np.zeros((1, RES, RES), np.float32)
    lines[0, RES // 2 - 1 : RES // 2 + 2, :] = 1.0   # a horizontal line through the centre, where the stroke is
    full = ink_table(curve, [cam], lines, width=2.0, tol_px=1.5)
    vis = ink_table(curve, [cam], lines, width=2.0, tol_px=1.5, depth=depth)
    assert len(vis.hit_pix) < 0.7 * len(full.hit_pix) and len(vis.pix) < 0.7 * len(full.pix)
    t = torch.from_numpy(depth)
    assert RenderSet([cam], None, None, t).hiding_depth() is None
    assert np.array_equal(RenderSet([cam], None, None, t, visible_targets=True).hiding_depth(), depth)
