"""Texture strokes (pipeline/stages/texture.py) on a sphere of radius 0.8 whose colour is red above the equator and
blue below (no Blender): the colour edges are the equator, the candidates lie on it, the strokes added to a
geometric great circle draw it within the geometric budget, and a mesh without an appearance keeps its curves
byte for byte; the stage is the only one keyed by the texture settings."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from pipeline.geometry.curves import evaluate
from pipeline.render.targets import RenderSet
from tests.evidence.test_evidence_stability import make_scene
from tests.evidence.test_texture_evidence import sphere_images, write_render_folder
from tests.render.test_texture_lines import two_colour_sphere

K = 0.5523  # a quarter circle's cubic Bézier handle


def great_circle(r: float = 0.8) -> torch.Tensor:
    """(4, 4, 3) the circle x = 0 of radius ``r`` as four quarter Béziers: a geometric curve set."""
    out = []
    for q in range(4):
        a, b = q * np.pi / 2, (q + 1) * np.pi / 2
        p0, p3 = np.array([0, np.cos(a), np.sin(a)]), np.array([0, np.cos(b), np.sin(b)])
        t0, t3 = np.array([0, -np.sin(a), np.cos(a)]), np.array([0, -np.sin(b), np.cos(b)])
        out.append(r * np.stack([p0, p0 + K * t0, p3 - K * t3, p3]))
    return torch.tensor(np.stack(out), dtype=torch.float32)


def _cfg(**over):
    from pipeline.config import load_config

    return load_config("cpu", {"run.n_curves": 12, **{f"stage2.{k}": v for k, v in over.items()}})


@pytest.fixture(scope="module")
def case():
    """Cameras, textured and untextured render sets of the sphere, the texture lines and evidence, the raw arrays,
    the sphere's colour-edge points."""
    from pipeline.render.targets import render_texture_lines
    from pipeline.evidence.stability import texture_evidence

    cams, depth, sil, _eq = make_scene()
    alb, surf = sphere_images(cams, depth)
    lines = torch.from_numpy(sil.astype(np.float32))
    common = dict(cameras=cams, freestyle=lines, depth=torch.from_numpy(depth), freestyle_visible=lines,
                  surface=torch.from_numpy(surf.astype(np.float32)).permute(0, 3, 1, 2).contiguous())
    plain = RenderSet(**common)
    textured = RenderSet(**common, albedo=torch.from_numpy(alb.astype(np.float32)).permute(0, 3, 1, 2).contiguous())
    tex = render_texture_lines(textured, _cfg().render)
    ev = texture_evidence(textured, tex, radius_px=_cfg().evidence.radius_px)
    return plain, textured, tex, ev, (cams, depth, sil, alb, surf), sphere_edges()


def sphere_mesh() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    V, F, C = two_colour_sphere()
    return 0.8 * V, F, C


def sphere_edges() -> np.ndarray:
    from pipeline.mesh.colour_edges import texture_edge_points

    return texture_edge_points(*sphere_mesh()[:2], colors=sphere_mesh()[2])


def test_texture_candidates_lie_on_the_colour_border(case):
    from pipeline.stages.texture import colour_edges, texture_curves

    edges = case[5]
    assert len(edges) == 64 and np.abs(edges[:, 1]).max() < 1e-9     # the equator's edge midpoints
    cand = texture_curves(edges, 4, _cfg().stage2, 0, great_circle())
    assert 1 <= len(cand) <= 4
    pts = evaluate(cand.double(), 32)
    assert float(pts[..., 1].abs().max()) < 0.01                       # on the equator
    assert float((pts.norm(dim=-1) - 0.8).abs().max()) < 0.03          # on the surface
    assert len(texture_curves(edges, 4, _cfg().stage2, 0, cand)) < len(cand)   # what is drawn is no candidate
    assert len(texture_curves(edges[:0], 4, _cfg().stage2, 0, great_circle())) == 0
    assert len(colour_edges(_clean_folder_only(case))) == 0


def _clean_folder_only(case):
    import tempfile
    from pathlib import Path

    d = Path(tempfile.mkdtemp())
    V, F, _ = sphere_mesh()
    np.savez(d / "mesh.npz", vertices=V, faces=F)                      # no colours, no texture
    return d


def test_strokes_added_to_a_great_circle_draw_the_equator(case):
    from pipeline.stages.registry import Timings
    from pipeline.stages.texture import add_strokes

    _plain, textured, _tex, _ev, _raw, edges = case
    cfg = _cfg()
    new, rec = add_strokes(great_circle(), cfg, textured, edges, Timings())
    assert 1 <= len(new) == rec["added"] <= rec["budget"] == 4 and rec["added"] <= rec["candidates"]  # 4 curves
    pts = evaluate(new.double(), 32)
    assert float(pts[..., 1].abs().max()) < 0.01
    assert all(b > a for a, b in zip(rec["drawn"], rec["drawn"][1:]))      # each one draws more colour edge
    assert rec["drawn"][-1] > 0.9
    assert min(rec["f_geometry"]) >= rec["f_geometry"][0] - cfg.stage2.texture_max_line_loss
    # a geometric budget no stroke can keep: nothing is added
    none, rec0 = add_strokes(great_circle(), _cfg(texture_max_line_loss=-1.0), textured, edges, Timings())
    assert len(none) == 0 and rec0["stop"] == "geometric line F"
    assert add_strokes(great_circle(), _cfg(texture_max_share=0.0), textured, edges, Timings())[1]["stop"] \
        == "no candidate"


def _stage_folders(tmp_path, raw, textured: bool, uniform: bool = False) -> dict:
    from pipeline.stages.optimize import write_curves

    cams, depth, sil, alb, surf = raw
    V, F, C = sphere_mesh()
    render = write_render_folder(tmp_path / f"render{int(textured)}", cams, depth, sil[:, 0],
                                 alb if textured else None, surf)
    shutil.copytree(render / "freestyle_visible", render / "freestyle")   # the hidden-line lines: the same here
    clean = tmp_path / f"clean{int(textured)}"
    clean.mkdir()
    colour = {"colors": np.full_like(C, 0.6) if uniform else C} if textured else {}
    np.savez(clean / "mesh.npz", vertices=V, faces=F, **colour)
    np.savez(clean / "render_mesh.npz", V=V, F=F, **colour)
    polish = tmp_path / f"polish{int(textured)}"
    polish.mkdir()
    write_curves(polish, great_circle(), [1, 1, 2, 2])
    return {"clean": clean, "render_train": render, "polish": polish}


@pytest.mark.parametrize("textured", [False, True])
def test_the_stage_keeps_an_untextured_mesh_s_curves_byte_for_byte(case, tmp_path, textured):
    from pipeline.stages.registry import StageContext
    from pipeline.stages.texture import STAGE

    inputs = _stage_folders(tmp_path, case[4], textured)
    from pipeline.stages.render import has_appearance

    assert has_appearance(inputs["clean"]) == textured
    cfg = _cfg(texture_strokes=True)
    assert STAGE.input_names(cfg)[-1] == "polish"
    out = tmp_path / f"out{int(textured)}"
    out.mkdir()
    summary = STAGE.run(StageContext(cfg=cfg, out=out, inputs=inputs))
    before = json.loads((inputs["polish"] / "curves.json").read_text())
    after = json.loads((out / "curves.json").read_text())
    record = json.loads((out / "stage.json").read_text())["texture"]
    if not textured:
        assert after == before and summary["added"] == 0 and record["stop"] == "no appearance"
        return
    n = summary["added"]
    assert n >= 1 and after["curves"][:4] == before["curves"] and after["stages"] == [1, 1, 2, 2] + [2] * n
    assert record["texture_curves"] == list(range(4, 4 + n))


def test_a_mesh_of_one_colour_gets_no_texture_stroke(case, tmp_path):
    from pipeline.stages.registry import StageContext
    from pipeline.stages.texture import STAGE

    inputs = _stage_folders(tmp_path, case[4], textured=True, uniform=True)
    out = tmp_path / "out"
    out.mkdir()
    summary = STAGE.run(StageContext(cfg=_cfg(texture_strokes=True), out=out, inputs=inputs))
    record = json.loads((out / "stage.json").read_text())["texture"]
    assert summary["added"] == 0 and record["stop"] == "no colour edge"
    assert json.loads((out / "curves.json").read_text()) == json.loads((inputs["polish"] / "curves.json").read_text())


def test_only_the_texture_stage_and_the_evaluation_see_the_texture_settings():
    from pipeline.config import load_config
    from pipeline.stages import keys_for
    from pipeline.stages.texture import final_curves_stage

    ext = {"mesh": "m" * 16, "keypoints": "", "encoder_stage1": "lines", "encoder_stage2": "lines"}
    on = load_config("cpu", {"stage2.texture_strokes": True})
    off = load_config("cpu", {"stage2.texture_strokes": False})
    a, b = keys_for(on, ext), keys_for(off, ext)
    assert final_curves_stage(on) == "texture" and final_curves_stage(off) == "polish"
    assert set(a) - set(b) == {"texture"} and set(b) <= set(a)
    assert {n for n in b if a[n] != b[n]} == {"eval"}          # the geometric curves: the same stages, same keys
    c = keys_for(load_config("cpu", {"stage2.texture_strokes": True, "stage2.texture_max_line_loss": 0.01}), ext)
    assert {n for n in a if a[n] != c[n]} == {"texture", "eval"}


def test_the_keypoints_read_the_texture_lines_of_a_textured_mesh(case):
    """The weight-free keypoints' evidence feature: kind 1 becomes the albedo's colour border (the equator) for a mesh
    with an appearance; the geometry kind and a mesh without one keep the line evidence stage's."""
    from pipeline.evidence.stability import evidence_from_arrays
    from pipeline.render.targets import canny_ink
    from pipeline.stages.keypoints import appearance_evidence

    plain, textured, _tex, _ev, (cams, depth, sil, _alb, _surf), _edges = case
    r = _cfg().render
    shading = canny_ink(textured.surface, sigma=r.canny_sigma, low=r.canny_low, high=r.canny_high).numpy()
    stage_ev = evidence_from_arrays(sil, depth, cams, canny_ink=shading)      # what LineEvidence writes
    assert appearance_evidence(stage_ev, plain, _cfg()) is stage_ev
    ev = appearance_evidence(stage_ev, textured, _cfg())
    geo = ev["kind"] == 0
    assert np.array_equal(ev["points"][geo], stage_ev["points"][stage_ev["kind"] == 0])
    tex = ev["points"][~geo]
    assert len(tex) > 100 and np.abs(tex[:, 1]).max() < 0.04                 # the equator, not the shading
