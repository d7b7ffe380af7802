"""``viewer.html`` in headless Chromium: a screenshot that shows the curves, and a scripted control-point
drag whose vertex positions match :mod:`pipeline.apps.deform` for the same edit."""

from __future__ import annotations

import base64

import numpy as np
import pytest
from PIL import Image

from export_helpers import chromium, clean_folder, page_data, page_test_output, sphere_curves  # noqa: F401
from pipeline.apps.deform import Skinning
from pipeline.apps.settings import DeformConfig
from pipeline.export import ExportContext
from pipeline.export.context import STAGE_COLORS
from pipeline.export.viewer import write_viewer
from pipeline.geometry.frame import Frame

CENTER, SCALE = [0.5, -1.0, 2.0], 2.5


def _viewer(tmp_path, clean, frame: Frame = Frame(CENTER, SCALE)):
    return write_viewer(sphere_curves(6), [1, 1, 1, 2, 2, 2], frame, tmp_path,
                        ExportContext(folders={"clean": clean}))


def _near(img: np.ndarray, hex_color: str, tol: float = 60.0) -> int:
    rgb = np.array([int(hex_color[i:i + 2], 16) for i in (1, 3, 5)])
    return int((np.abs(img - rgb).sum(axis=-1) < tol).sum())


@pytest.mark.slow
def test_viewer_screenshot_shows_the_curves(tmp_path, clean_folder):  # noqa: F811
    page = _viewer(tmp_path, clean_folder)
    assert "https://" not in page.read_text().split('<script id="three-src"')[0]  # nothing from the network
    shots = {}
    for name, frag in (("curves", "#mesh=0&xray=0"), ("mesh", "")):
        png = tmp_path / f"{name}.png"
        r = chromium(["--window-size=640,480", "--virtual-time-budget=8000", f"--screenshot={png}",
                      page.as_uri() + frag], tmp_path / f"profile-{name}")
        assert png.is_file(), r.stderr[-2000:]
        shots[name] = np.asarray(Image.open(png).convert("RGB")).astype(float)
    curves = shots["curves"]
    assert curves.shape == (480, 640, 3)
    # stage I and stage II tubes, each in its colour, on a white page
    assert _near(curves, STAGE_COLORS[1]) > 40 and _near(curves, STAGE_COLORS[2]) > 40
    assert (curves.sum(axis=-1) > 740).mean() > 0.7
    # with the mesh: a large non-white area
    assert (shots["mesh"].sum(axis=-1) < 700).mean() > 0.05


@pytest.mark.slow
@pytest.mark.parametrize("up", ["y", "z"])  # z: the page maps its edits back through the up-axis rotation
def test_viewer_drag_deforms_like_python(tmp_path, clean_folder, up):  # noqa: F811
    frame = Frame.for_up(CENTER, SCALE, up)
    page = _viewer(tmp_path, clean_folder, frame)
    r = chromium(["--window-size=640,480", "--virtual-time-budget=8000", "--dump-dom",
                  page.as_uri() + "#test=drag&curve=1&cp=2&dx=45&dy=-35"], tmp_path / "profile")
    out = page_test_output(r.stdout)
    assert "error" not in out, out
    before, after = np.array(out["before"]), np.array(out["after"])
    assert np.linalg.norm(after - before) > 0.05 * SCALE          # the drag moved the control point
    data = page_data(page.read_text())
    V = np.frombuffer(base64.b64decode(data["mesh"]["vertices"]), "<f4").reshape(-1, 3).astype(np.float64)
    curves = np.asarray(data["curves"], dtype=np.float64)
    assert np.abs(before - frame.to_original(curves[1, 2])).max() < 1e-9   # the page's file coordinates
    d = data["deform"]
    skin = Skinning.build(V, curves, DeformConfig(tau=d["tau"], top_k=d["top_k"], samples_per_curve=d["samples_per_curve"]))
    edited = curves.copy()
    edited[1, 2] = frame.to_normalized(after)                       # the same edit: {curve 1, control_point 2, after}
    expected = frame.to_original(skin.deform(edited))
    got = np.asarray(out["vertices"]).reshape(-1, 3)
    assert got.shape == expected.shape == (642, 3)
    assert np.abs(got - expected).max() < 1e-4
    moved = np.linalg.norm(expected - frame.to_original(V), axis=1)
    assert (moved > 1e-3).sum() > 5                                 # the mesh did follow the curve


def test_viewer_data_carries_vertex_colours(clean_folder):  # noqa: F811
    from pipeline.export.viewer import viewer_data
    from pipeline.mesh.appearance import srgb_decode

    with np.load(clean_folder / "render_mesh.npz") as d:
        arrays = dict(d)
    colors = np.where(arrays["vertices"][:, 1:2] > 0, [[1.0, 0.0, 0.0]], [[0.2, 0.4, 1.0]])
    np.savez(clean_folder / "render_mesh.npz", **arrays, colors=colors)
    data = viewer_data(sphere_curves(2), [1, 2], Frame(CENTER, SCALE), ExportContext(folders={"clean": clean_folder}))
    got = np.frombuffer(base64.b64decode(data["mesh"]["colors"]), "<f4").reshape(-1, 3)
    assert np.allclose(got, srgb_decode(colors), atol=1e-6)   # linear, as three.js's vertex colours


@pytest.mark.slow
def test_texture_strokes_are_their_own_group_in_the_viewer(tmp_path, clean_folder):  # noqa: F811
    """curves.json's ``texture`` flags: those stage-II curves get the texture group's colour and toggle."""
    from pipeline.export.context import TEXTURE_COLOR, TEXTURE_GROUP, TEXTURE_NAME
    from pipeline.export.viewer import display_groups, viewer_data

    stages = [1, 1, 1, 2, 2, 2]
    ctx = ExportContext(folders={"clean": clean_folder}, curve_extra=[{"texture": i >= 4} for i in range(6)])
    assert display_groups(stages, ctx) == ["1", "1", "1", "2", TEXTURE_GROUP, TEXTURE_GROUP]
    assert display_groups(stages) == ["1", "1", "1", "2", "2", "2"]
    data = viewer_data(sphere_curves(6), stages, Frame(CENTER, SCALE), ctx)
    assert data["stages"] == stages and data["stage_names"][TEXTURE_GROUP] == TEXTURE_NAME
    page = write_viewer(sphere_curves(6), stages, Frame(CENTER, SCALE), tmp_path, ctx)
    assert page_data(page.read_text())["groups"] == ["1", "1", "1", "2", TEXTURE_GROUP, TEXTURE_GROUP]
    png = tmp_path / "texture.png"
    r = chromium(["--window-size=640,480", "--virtual-time-budget=8000", f"--screenshot={png}",
                  page.as_uri() + "#mesh=0&xray=0"], tmp_path / "profile-texture")
    assert png.is_file(), r.stderr[-2000:]
    img = np.asarray(Image.open(png).convert("RGB")).astype(float)
    assert _near(img, TEXTURE_COLOR) > 40 and _near(img, STAGE_COLORS[2]) > 20 and _near(img, STAGE_COLORS[1]) > 40
