"""Stage II's texture strokes on an analytic sphere whose albedo is red above the equator and blue below (no
Blender): the budget follows the stable texture evidence, the texture curves start on the colour border, and the
targets of stage II, the final choice and the polish hold the texture lines; a mesh without an appearance (no
albedo renders) gets no texture curve and exactly the starts, targets and final choice of texture strokes off."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.geometry.curves import evaluate
from pipeline.render.targets import RenderSet
from tests.evidence.test_evidence_stability import make_scene
from tests.evidence.test_texture_evidence import sphere_images


@pytest.fixture(scope="module")
def case():
    """Cameras, textured and untextured render sets of the sphere, the textured one's evidence, surface samples."""
    from pipeline.config import load_config
    from pipeline.evidence.stability import evidence_from_arrays
    from pipeline.render.targets import render_texture_lines

    cams, depth, sil, _eq = make_scene()
    alb, surf = sphere_images(cams, depth)
    lines = torch.from_numpy(sil.astype(np.float32))
    common = dict(cameras=cams, freestyle=lines, depth=torch.from_numpy(depth), freestyle_visible=lines,
                  surface=torch.from_numpy(surf.astype(np.float32)).permute(0, 3, 1, 2).contiguous())
    plain = RenderSet(**common)
    textured = RenderSet(**common, albedo=torch.from_numpy(alb.astype(np.float32)).permute(0, 3, 1, 2).contiguous())
    tex = render_texture_lines(textured, load_config("cpu").render)
    ev = evidence_from_arrays(sil, depth, cams, canny_ink=tex[:, None])
    rng = np.random.default_rng(0)
    s = rng.normal(size=(3000, 3))
    return cams, plain, textured, ev, 0.8 * s / np.linalg.norm(s, axis=1, keepdims=True)


def _cfg(**over):
    from pipeline.config import load_config

    over = {"texture_strokes": True, **over}   # off in the presets (docs/method.md): on here unless a test says
    return load_config("cpu", {"views.n_azim": 8, "stage2.n_curves": 6, "stage2.outline_curves": 3,
                               "stage2.outline_views": 2, **{f"stage2.{k}": v for k, v in over.items()}})


def test_budget_follows_the_stable_texture_evidence(case):
    from pipeline.stages.optimize import texture_budget

    _cams, plain, textured, ev, _surf = case
    st = _cfg().stage2
    n, rec = texture_budget(2, st, ev, textured)
    assert rec["stable_texture_points"] > 100 and rec["stable_geometry_points"] > 0
    expect = round(6 * min(st.texture_max_share, rec["stable_texture_points"] / rec["stable_geometry_points"]))
    assert n == expect and n >= 1
    assert texture_budget(2, _cfg(texture_max_share=0.2).stage2, ev, textured)[0] == round(6 * 0.2)
    assert texture_budget(2, st, ev, plain) == (0, {})                                 # no appearance
    assert texture_budget(2, _cfg(texture_strokes=False).stage2, ev, textured) == (0, {})
    assert texture_budget(1, st, ev, textured) == (0, {})                              # stage I: never


def test_texture_curves_start_on_the_colour_border(case):
    from pipeline.stages.optimize import initial_curves, texture_budget

    _cams, _plain, textured, ev, surf = case
    cfg = _cfg()
    n, _ = texture_budget(2, cfg.stage2, ev, textured)
    curves, note = initial_curves(2, cfg.stage2, cfg, surf, None, ev, textured, n_texture=n)
    assert len(curves) == 6 and note["texture"] >= 1
    assert note["outline"] + note["evidence"] + note["furthest"] + note["texture"] == 6
    tex = evaluate(curves[-note["texture"]:].double(), 32)
    assert float(tex[..., 1].abs().max()) < 0.05                       # on the equator
    assert float((tex.norm(dim=-1) - 0.8).abs().max()) < 0.03          # on the surface


def test_untextured_or_off_gives_the_curves_and_targets_of_before(case):
    """No albedo: zero texture curves, the same starts, final-choice and polish targets as texture strokes off."""
    from pipeline.optimize.polish import polish_targets
    from pipeline.stages.optimize import initial_curves, texture_budget
    from pipeline.stages.select import target_lines, texture_targets

    _cams, plain, textured, ev, surf = case
    on, off = _cfg(), _cfg(texture_strokes=False)
    n, _ = texture_budget(2, on.stage2, ev, plain)
    assert n == 0
    a, na = initial_curves(2, on.stage2, on, surf, None, ev, plain, n_texture=n)
    b, nb = initial_curves(2, off.stage2, off, surf, None, ev, plain)
    assert torch.equal(a, b) and na == nb and "texture" not in na
    assert texture_targets(on, plain) is None and texture_targets(off, textured) is None
    assert target_lines(on, plain) is plain.freestyle and target_lines(off, textured) is textured.freestyle
    # textured and on: the equator joins the targets (inside the silhouette, where Freestyle has no line)
    t = target_lines(on, textured)
    assert float(t.sum()) > float(textured.freestyle.sum()) + 100 and bool((t >= textured.freestyle).all())
    V, F = np.zeros((3, 3)), np.array([[0, 1, 2]])
    V[1, 0], V[2, 1] = 1.0, 1.0
    p0 = polish_targets(plain, V, F, width=1.5, seed=0)
    p1 = polish_targets(plain, V, F, width=1.5, seed=0, texture=texture_targets(on, plain))
    assert np.array_equal(p0.lines, p1.lines) and torch.equal(p0.dist_visible, p1.dist_visible)
    p2 = polish_targets(textured, V, F, width=1.5, seed=0, texture=texture_targets(on, textured))
    assert p2.lines.sum() > p0.lines.sum() and float(p2.dist_visible.mean()) < float(p0.dist_visible.mean())
