"""The turntable's depth cue: curve parts behind the surface are drawn at ``eval.turntable_hidden`` ink."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from pipeline.geometry.cameras import make_camera, project
from pipeline.export.turntable import turntable_ink
from pipeline.geometry.distance import raycasting_scene


def _ring(radius: float = 1.05) -> torch.Tensor:
    """Four Bézier quarters approximating the horizontal circle y = 0 of ``radius`` (N, 4, 3)."""
    k = 4.0 / 3.0 * np.tan(np.pi / 8)
    out = []
    for q in range(4):
        a0, a1 = q * np.pi / 2, (q + 1) * np.pi / 2
        p0 = np.array([np.cos(a0), 0, np.sin(a0)])
        p3 = np.array([np.cos(a1), 0, np.sin(a1)])
        t0 = np.array([-np.sin(a0), 0, np.cos(a0)])
        t1 = np.array([-np.sin(a1), 0, np.cos(a1)])
        out.append(np.stack([p0, p0 + k * t0, p3 - k * t1, p3]) * radius)
    return torch.tensor(np.stack(out), dtype=torch.float32)


@pytest.fixture(scope="module")
def scene():
    s = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    cam = make_camera(30.0, 0.0, 2.2, 60.0, 128)
    eye = np.asarray(cam.eye, dtype=np.float64)
    # the ring's point nearest the camera (in front of the sphere) and the one farthest (behind it)
    ring_dir = eye * np.array([1, 0, 1]) / np.linalg.norm(eye * np.array([1, 0, 1]))
    pts = torch.tensor(np.stack([ring_dir, -ring_dir]) * 1.05, dtype=torch.float32)
    uv, _ = project(pts[None], [cam])
    pix = np.round(uv[0, 0].numpy()).astype(int)
    return raycasting_scene(np.asarray(s.vertices), np.asarray(s.faces)), cam, pix


def _ink_at(ink: torch.Tensor, uv) -> float:
    x, y = uv
    return float(ink[0, 0, y - 1:y + 2, x - 1:x + 2].max())


@pytest.mark.parametrize("hidden", [0.0, 0.3, 1.0])
def test_front_of_the_ring_is_black_and_its_back_is_drawn_at_the_hidden_ink(scene, hidden):
    mesh, cam, pix = scene
    ink = turntable_ink(_ring(), [cam], mesh, 12.0, hidden)
    assert ink.shape == (1, 1, 128, 128)
    assert _ink_at(ink, pix[0]) > 0.9                       # the front arc: visible
    plain = turntable_ink(_ring(), [cam], mesh, 12.0, 1.0)
    assert _ink_at(plain, pix[1]) > 0.9                     # the back arc, drawn in the plain render
    assert _ink_at(ink, pix[1]) == pytest.approx(hidden * _ink_at(plain, pix[1]), abs=0.02)


def test_all_alike_is_the_plain_render(scene):
    from pipeline.render.curves import render_curves

    mesh, cam, _ = scene
    assert torch.equal(turntable_ink(_ring(), [cam], mesh, 12.0, 1.0), render_curves(_ring(), [cam], width_at_512=12.0))


def test_hidden_ink_out_of_range_is_a_config_error():
    from pipeline.config import load_config
    from pipeline.errors import UserError

    with pytest.raises(UserError, match="turntable_hidden"):
        load_config("cpu", overrides={"eval.turntable_hidden": 1.5})
