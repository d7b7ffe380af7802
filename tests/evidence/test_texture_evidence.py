"""Texture evidence (no Blender): an analytic sphere whose albedo is red above the equator and blue below gives the
texture strokes' evidence (kind 1) on its colour border, stable from every view; a sphere of one colour gives
none; the line evidence stage's kind 1 stays the Canny edges of the lit surface renders (LineEvidence on a render
folder)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from pipeline.evidence.lift import camera_arrays, unproject_pixels
from pipeline.evidence.stability import KIND_TEXTURE, evidence_from_arrays, read_evidence
from tests.evidence.test_evidence_stability import make_scene

TOP, BOTTOM = (0.9, 0.2, 0.1), (0.1, 0.3, 0.9)


def sphere_images(cams, depth, two_colours: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(V, R, R, 3) albedo (TOP above the equator, BOTTOM below; or all grey) and a Lambert-lit grey surface
    render, white background, both in [0, 1]."""
    c2w, _w2c, f, res = camera_arrays(cams)
    alb = np.ones(depth.shape + (3,))
    surf = np.ones(depth.shape + (3,))
    for k in range(len(cams)):
        i, j = np.nonzero(np.isfinite(depth[k]))
        p = unproject_pixels(i, j, depth[k][i, j], c2w[k], f, res)
        col = np.where((p[:, 1] > 0)[:, None], TOP, BOTTOM) if two_colours else np.full((len(p), 3), 0.6)
        alb[k][i, j] = col
        light = np.array([0.3, 0.8, 0.5]) / np.linalg.norm([0.3, 0.8, 0.5])
        surf[k][i, j] = (0.3 + 0.6 * np.clip(p @ light / 0.8, 0, 1))[:, None]
    return alb, surf


def write_render_folder(folder: Path, cams, depth, lines, albedo=None, surface=None) -> Path:
    """A render folder as pipeline.render writes it: cameras.json, depth/, freestyle_visible/, albedo/, surface/."""
    folder.mkdir(parents=True)
    (folder / "cameras.json").write_text(json.dumps({"cameras": [c.to_dict() for c in cams]}))
    for sub, stack in (("depth", depth), ("freestyle_visible", lines), ("albedo", albedo), ("surface", surface)):
        if stack is None:
            continue
        (folder / sub).mkdir()
        for k, img in enumerate(stack):
            if sub == "depth":
                np.save(folder / sub / f"{k:04d}.npy", img)
            elif sub == "freestyle_visible":
                Image.fromarray(((1.0 - img) * 255).round().astype(np.uint8)).save(folder / sub / f"{k:04d}.png")
            else:
                Image.fromarray((img * 255).round().astype(np.uint8)).save(folder / sub / f"{k:04d}.png")
    return folder


@pytest.fixture(scope="module")
def scene():
    cams, depth, sil, _eq = make_scene()
    return cams, depth, sil[:, 0]


def _run_stage(tmp_path: Path, folder: Path) -> tuple[dict, dict]:
    from pipeline.config import load_config
    from pipeline.stages.evidence import STAGE
    from pipeline.stages.registry import StageContext

    out = tmp_path / f"ev{len(list(tmp_path.glob('ev*')))}"
    out.mkdir()
    summary = STAGE.run(StageContext(cfg=load_config("cpu"), out=out, inputs={"render_train": folder}))
    return read_evidence(out / "evidence.npz"), summary


def _texture_evidence(scene, two_colours: bool = True) -> dict:
    """The lifted texture lines (:func:`pipeline.evidence.stability.texture_evidence`, the keypoints' and Refine's)
    of the sphere."""
    from pipeline.config import load_config
    from pipeline.evidence.stability import texture_evidence
    from pipeline.render.targets import RenderSet, render_texture_lines

    cams, depth, sil = scene
    alb, surf = sphere_images(cams, depth, two_colours)
    as_t = lambda a: torch.from_numpy(a.astype(np.float32)).permute(0, 3, 1, 2).contiguous()  # noqa: E731
    lines_t = torch.from_numpy(sil[:, None].astype(np.float32))
    renders = RenderSet(cameras=cams, freestyle=lines_t, surface=as_t(surf), depth=torch.from_numpy(depth),
                        freestyle_visible=lines_t, albedo=as_t(alb))
    cfg = load_config("cpu")
    return texture_evidence(renders, render_texture_lines(renders, cfg.render), radius_px=cfg.evidence.radius_px)


def test_texture_evidence_lies_on_the_colour_border_and_is_stable(scene):
    ev = _texture_evidence(scene)
    tex = ev["kind"] == KIND_TEXTURE
    assert tex.sum() > 100
    assert np.abs(ev["points"][tex, 1]).max() < 0.04                       # on the equator (y = 0) ...
    assert np.abs(np.linalg.norm(ev["points"][tex], axis=1) - 0.8).max() < 0.02   # ... on the surface
    assert np.median(ev["stability"][tex]) > 0.8
    # all around the equator, not one side
    ang = np.degrees(np.arctan2(ev["points"][tex, 2], ev["points"][tex, 0]))
    assert len(np.unique((ang // 30).astype(int))) == 12


def test_one_colour_has_no_texture_evidence(scene):
    ev = _texture_evidence(scene, two_colours=False)
    assert not (ev["kind"] == KIND_TEXTURE).any()
    assert (ev["kind"] == 0).sum() > 300


@pytest.mark.parametrize("albedo", [False, True])
def test_the_line_evidence_holds_the_canny_edges_of_the_surface_renders(scene, tmp_path, albedo):
    """With or without an appearance, the evidence stage's kind 1 is the Canny edges of the lit surface renders,
    byte for byte (the texture strokes lift the albedo's texture lines themselves)."""
    from pipeline.config import load_config
    from pipeline.render.targets import canny_ink

    cams, depth, sil = scene
    alb, surf = sphere_images(cams, depth)
    folder = write_render_folder(tmp_path / "r", cams, depth, sil, alb if albedo else None, surf)
    ev, summary = _run_stage(tmp_path, folder)
    assert summary["texture_source"] == "surface"
    r = load_config("cpu").render
    rgb = torch.from_numpy(np.stack([np.asarray(Image.open(folder / "surface" / f"{k:04d}.png"), dtype=np.float32)
                                     for k in range(len(cams))]) / 255.0).permute(0, 3, 1, 2)
    canny = canny_ink(rgb, sigma=r.canny_sigma, low=r.canny_low, high=r.canny_high).numpy()
    ink = np.stack([1.0 - np.asarray(Image.open(folder / "freestyle_visible" / f"{k:04d}.png"), dtype=np.float32)
                    / 255.0 for k in range(len(cams))])[:, None]
    before = evidence_from_arrays(ink, depth, cams, canny_ink=canny, radius_px=load_config("cpu").evidence.radius_px)
    assert set(ev) == set(before)
    for k in before:
        assert ev[k].dtype == before[k].dtype and np.array_equal(ev[k], before[k]), k
