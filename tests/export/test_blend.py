"""``curves.blend`` read back with bpy (in its own process): curves, materials, mesh, camera, animation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

from export_helpers import clean_folder, sphere_curves  # noqa: F401  (fixture)
from pipeline.config.schema import Config
from pipeline.export import ExportContext
from pipeline.export.blend import control_points, read_blend, write_blend
from pipeline.export.curves_json import STAGE_REFINE
from pipeline.geometry.cameras import make_camera
from pipeline.geometry.frame import Frame

CENTER, SCALE = np.array([0.5, -1.0, 2.0]), 2.5


def _z_up(p: np.ndarray) -> np.ndarray:
    """The y-up project frame as Blender's world shows it (+90 degrees about x): (x, y, z) -> (x, -z, y)."""
    return np.array([p[0], -p[2], p[1]])


@pytest.mark.slow
def test_blend_holds_the_curves_mesh_camera_and_turntable(tmp_path, clean_folder):  # noqa: F811
    cfg = Config()
    cfg.eval.turntable_views, cfg.eval.turntable_elev = 8, 20.0
    curves = sphere_curves(5)
    stages = [1, 1, 2, 2, STAGE_REFINE]
    texture = [{"texture": i == 3} for i in range(5)]        # the second stage-II curve is a texture stroke
    path = write_blend(curves, stages, Frame(CENTER, SCALE), tmp_path,
                       ExportContext(cfg=cfg, folders={"clean": clean_folder}, curve_extra=texture))
    png = tmp_path / "frame.png"
    doc = read_blend(path, render={"png": str(png), "frame": 1, "res": 96, "samples": 4})

    assert doc["blender"].startswith("5.")
    assert [c["name"] for c in doc["curves"]] == [f"curve_{i:03d}" for i in range(5)]
    assert all(c["splines"] == 1 and c["bezier_points"] == 2 and c["bevel"] > 0 for c in doc["curves"])
    expected = curves.double().numpy() * SCALE + CENTER          # curves.json's points in original coordinates
    assert np.allclose(control_points(doc), expected, atol=1e-5 * SCALE)
    assert [c["material"] for c in doc["curves"]] == ["curves stage I"] * 2 + ["curves stage II", "curves texture strokes",
                                                                               "curves refine"]
    (shape,) = doc["meshes"]
    assert shape["name"] == "Shape" and shape["polygons"] == 1280 and shape["uv_layers"] == 1
    assert np.allclose(doc["root_rotation"], [math.pi / 2, 0, 0], atol=1e-6)
    # the camera orbits like the pipeline's turntable: frame k is azimuth 360 (k - 1) / n
    assert doc["frames"] == [1, 8]
    for cam in doc["camera"]:
        azim = 360.0 * (cam["frame"] - 1) / 8
        eye = make_camera(20.0, azim, cfg.views.radius).eye * SCALE + CENTER
        assert np.allclose(cam["location"], _z_up(eye), atol=1e-4 * SCALE), (cam, azim)
    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    assert img.shape == (96, 96, 3) and img.std() > 5          # something was rendered, not a blank frame


@pytest.mark.slow
def test_blend_of_a_z_up_file_keeps_its_coordinates_and_orbits_its_up_axis(tmp_path, clean_folder):  # noqa: F811
    cfg = Config()
    cfg.eval.turntable_views, cfg.eval.turntable_elev = 8, 20.0
    frame = Frame.for_up(CENTER, SCALE, "z")
    curves = sphere_curves(3)
    doc = read_blend(write_blend(curves, [1, 2, 2], frame, tmp_path, ExportContext(cfg=cfg, folders={"clean": clean_folder})))
    # the curve objects hold the file's own (z-up) coordinates, and a z-up file needs no turn in z-up Blender
    assert np.allclose(control_points(doc), frame.to_original(curves), atol=1e-5 * SCALE)
    assert np.allclose(doc["root_rotation"], [0.0, 0.0, 0.0], atol=1e-6)
    for cam in doc["camera"]:  # the turntable orbits the file's up axis (+z): the pipeline's views, in file coordinates
        eye = make_camera(20.0, 360.0 * (cam["frame"] - 1) / 8, cfg.views.radius).eye
        assert np.allclose(cam["location"], frame.to_original(eye), atol=1e-4 * SCALE), cam
    heights = [cam["location"][2] for cam in doc["camera"]]
    assert heights[0] == pytest.approx(heights[1], abs=1e-4 * SCALE)
