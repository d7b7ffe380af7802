"""Clutter-aware training targets (pipeline/render/clutter.py, pipeline/stages/render.py): fins inside a shell with
windows draw their hidden lines through many layers, which is detected, and their training targets are the visible
lines; one solid keeps its hidden lines."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from PIL import Image

from pipeline.config import load_config
from pipeline.geometry.cameras import make_camera
from pipeline.mesh.clean import clean_mesh, write_clean_mesh
from pipeline.mesh.fixtures import scan_like, shell_with_parts
from pipeline.render.clutter import depth_complexity
from pipeline.stages.registry import StageContext, run_stage
from pipeline.stages.render import TRAIN, hidden_layers, training_cameras


def _mesh(m: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_depth_complexity_counts_the_layers_a_ray_crosses():
    cams = [make_camera(e, a, res=64) for e, a in ((0, 0), (20, 90), (30, 200))]
    V, F = _mesh(trimesh.creation.icosphere(subdivisions=4, radius=0.8))
    np.testing.assert_allclose(depth_complexity(V, F, cams), 2.0, atol=0.05)   # a closed solid: in and out
    inner = trimesh.creation.icosphere(subdivisions=4, radius=0.4)
    V2 = np.concatenate([V, inner.vertices])
    F2 = np.concatenate([F, np.asarray(inner.faces) + len(V)])
    # an inner sphere of half the radius covers a quarter of the outer one's pixels: 2 + 2 / 4 layers on average
    np.testing.assert_allclose(depth_complexity(V2, F2, cams), 2.5, atol=0.1)
    assert depth_complexity(V + 10.0, F, cams[:1])[0] == 0.0                   # out of sight: no pixel covered
    # independent of the image resolution (a mean over the covered pixels)
    assert abs(depth_complexity(V2, F2, cams, res=48) - depth_complexity(V2, F2, cams, res=96)).max() < 0.1


def _clean(tmp_path, path):
    out = tmp_path / f"clean-{path.stem}"
    write_clean_mesh(clean_mesh(path), out)
    return out


CFG = {"views.res": 96, "views.n_azim": 8, "render.freestyle_samples": 4, "render.surface_samples": 1}


def test_fins_in_a_shell_are_cluttered_and_one_solid_is_not(tmp_path):
    cfg = load_config("smoke", CFG)
    cams = training_cameras(cfg)
    parts = hidden_layers(_clean(tmp_path, shell_with_parts(tmp_path / "a")[0]), cams, cfg)
    solid = hidden_layers(_clean(tmp_path, scan_like(tmp_path / "s", n_floaters=0)[0]), cams, cfg)
    assert parts["targets"] == "visible lines" and parts["layers"] > 2 * cfg.render.hidden_layers_max
    assert solid["targets"] == "hidden lines" and 2.0 <= solid["layers"] < 0.9 * cfg.render.hidden_layers_max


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
    read = lambda f: np.asarray(Image.open(f).convert("L"))  # noqa: E731
    out, info = results["parts"]
    names = sorted(f.name for f in (out / "freestyle_visible").glob("*.png"))
    assert len(names) == len(training_cameras(cfg))
    for n in names:                                       # the targets are the visible-line drawings
        np.testing.assert_array_equal(read(out / "freestyle" / n), read(out / "freestyle_visible" / n))
    assert sum("surface layers" in w for w in info["warnings"]) == 1
    rec = json.loads((out / "render_info.json").read_text())
    assert rec["hidden_layers"]["targets"] == "visible lines" and "freestyle" not in rec["kind_seconds"]
    assert "visible" in json.loads((out / "cameras.json").read_text())["freestyle_targets"]
    out, info = results["solid"]                           # hidden lines kept: more ink than the visible lines
    assert not any("surface layers" in w for w in info["warnings"])
    more = [(read(out / "freestyle" / n) < 128).sum() > (read(out / "freestyle_visible" / n) < 128).sum()
            for n in names]
    assert np.mean(more) > 0.5
    off = load_config("smoke", {**CFG, "render.hidden_lines": False})
    out = tmp_path / "rt-off"
    out.mkdir()
    run_stage(TRAIN, StageContext(cfg=off, out=out, inputs={"clean": tmp_path / "clean-assembly"}, mesh="a.obj"), {})
    assert "hidden_layers" not in json.loads((out / "render_info.json").read_text())   # nothing to decide
