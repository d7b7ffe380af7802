"""Clutter-aware training targets (pipeline/render/clutter.py, pipeline/stages/render.py): parts inside a shell with
windows draw a tangle of hidden lines, which is detected, and their training targets are the visible lines; one
solid keeps its hidden lines."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from pipeline.config import load_config
from pipeline.geometry.cameras import view_grid
from pipeline.mesh.clean import clean_mesh, write_clean_mesh
from pipeline.mesh.fixtures import scan_like, shell_with_parts
from pipeline.render.clutter import hidden_clutter, probe_views
from pipeline.stages.registry import StageContext, run_stage
from pipeline.stages.render import TRAIN, clutter_probe


def test_hidden_clutter_counts_hidden_only_pixels_per_surface_pixel():
    rng = np.random.default_rng(0)
    depth = np.where(rng.random((3, 16, 16)) < 0.5, 1.0, np.inf)
    hidden = rng.random((3, 16, 16))
    visible = rng.random((3, 1, 16, 16))
    expect = [((hidden[k] > 0.5) & ~(visible[k, 0] > 0.5)).sum() / np.isfinite(depth[k]).sum() for k in range(3)]
    np.testing.assert_allclose(hidden_clutter(hidden, visible, depth), expect)
    assert hidden_clutter(np.ones((1, 4, 4)), np.zeros((1, 4, 4)), np.full((1, 4, 4), np.inf))[0] == 16.0


def test_probe_views_look_from_four_sides():
    cams = view_grid(3, 16)
    views = probe_views(3, 16)
    assert len(views) == 4
    az = sorted(cams[i].azim % 360 for i in views)
    assert np.allclose(np.diff(az), 90.0)
    assert len({cams[i].elev for i in views}) == 3


def _clean(tmp_path, path):
    out = tmp_path / f"clean-{path.stem}"
    write_clean_mesh(clean_mesh(path), out)
    return out


CFG = {"views.res": 160, "views.n_azim": 8, "render.freestyle_samples": 4, "render.surface_samples": 1}


@pytest.mark.slow
def test_an_assembly_in_a_shell_is_cluttered_and_one_solid_is_not(tmp_path):
    cfg = load_config("smoke", CFG)
    from pipeline.stages.render import training_cameras

    cams = training_cameras(cfg)
    parts = clutter_probe(_clean(tmp_path, shell_with_parts(tmp_path / "a")[0]), cams, cfg, tmp_path / "p1")
    solid = clutter_probe(_clean(tmp_path, scan_like(tmp_path / "s", n_floaters=0)[0]), cams, cfg, tmp_path / "p2")
    assert parts["targets"] == "visible lines" and parts["mean"] > 1.25 * cfg.render.hidden_clutter_max
    assert solid["targets"] == "hidden lines" and solid["mean"] < 0.5 * cfg.render.hidden_clutter_max
    assert not (tmp_path / "p1").exists()                 # the probe renders are not kept


@pytest.mark.slow
def test_the_training_stage_takes_the_visible_lines_where_the_hidden_ones_clutter(tmp_path):
    cfg = load_config("smoke", CFG)
    results = {}
    for name, path in (("parts", shell_with_parts(tmp_path / "a")[0]),
                       ("solid", scan_like(tmp_path / "s", n_floaters=0)[0])):
        clean = _clean(tmp_path, path)
        out = tmp_path / f"rt-{name}"
        out.mkdir()
        info = run_stage(TRAIN, StageContext(cfg=cfg, out=out, inputs={"clean": clean}, mesh=str(path)), {})
        results[name] = (out, info)
    out, info = results["parts"]
    read = lambda f: np.asarray(Image.open(f).convert("L"))  # noqa: E731
    for f in sorted((out / "freestyle_visible").glob("*.png")):
        np.testing.assert_array_equal(read(out / "freestyle" / f.name), read(f))
    assert len(list((out / "freestyle").glob("*.png"))) == len(TRAIN_VIEWS(cfg))
    assert sum("hidden lines cover" in w for w in info["warnings"]) == 1
    meta = json.loads((out / "render_info.json").read_text())["hidden_clutter"]
    assert meta["targets"] == "visible lines" and len(meta["views"]) == 4
    assert "visible" in json.loads((out / "cameras.json").read_text())["freestyle_targets"]
    out, info = results["solid"]                           # hidden lines kept: more ink than the visible lines
    assert info["warnings"] == [] or not any("hidden lines cover" in w for w in info["warnings"])
    more = [(read(out / "freestyle" / f.name) < 128).sum() > (read(f) < 128).sum()
            for f in sorted((out / "freestyle_visible").glob("*.png"))]
    assert np.mean(more) > 0.5
    off = load_config("smoke", {**CFG, "render.hidden_lines": False})
    out = tmp_path / "rt-off"
    out.mkdir()
    run_stage(TRAIN, StageContext(cfg=off, out=out, inputs={"clean": tmp_path / "clean-assembly"}, mesh="a.obj"), {})
    assert "hidden_clutter" not in json.loads((out / "render_info.json").read_text())   # nothing to measure


def TRAIN_VIEWS(cfg):
    from pipeline.stages.render import training_cameras

    return training_cameras(cfg)
