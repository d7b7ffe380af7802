"""Target images (pipeline/render/targets.py): reading a render folder, Canny ink, the stage-II union."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from pipeline.geometry.cameras import make_camera
from pipeline.render.targets import RenderSet, canny_ink, load_render_set, stage2_line_targets

RES = 32


def _step(res: int = 48, col: int = 20, lo: float = 0.0, hi: float = 1.0, channels=(0, 1, 2)) -> torch.Tensor:
    """(1, 3, res, res) image: ``lo`` left of column ``col``, ``hi`` from it on (in the given channels)."""
    img = torch.full((1, 3, res, res), lo)
    for c in channels:
        img[:, c, :, col:] = hi
    return img


def _write_folder(folder, cams, kinds=("freestyle", "surface", "depth")):
    """A render folder as pipeline.render writes it, with known pixel values per view."""
    rng = np.random.default_rng(0)
    folder.mkdir()
    (folder / "cameras.json").write_text(json.dumps({"cameras": [c.to_dict() for c in cams], "kinds": list(kinds)}))
    data = {"gray": rng.integers(0, 256, (len(cams), RES, RES), dtype=np.uint8),
            "rgb": rng.integers(0, 256, (len(cams), RES, RES, 3), dtype=np.uint8),
            "depth": rng.uniform(1.2, 3.2, (len(cams), RES, RES)).astype(np.float32)}
    data["depth"][:, :4] = np.inf                                   # background rows
    for k in kinds:
        (folder / k).mkdir()
    for i in range(len(cams)):
        if "freestyle" in kinds:
            Image.fromarray(data["gray"][i], "L").save(folder / "freestyle" / f"{i:04d}.png")
        if "surface" in kinds:
            Image.fromarray(data["rgb"][i], "RGB").save(folder / "surface" / f"{i:04d}.png")
        if "depth" in kinds:
            np.save(folder / "depth" / f"{i:04d}.npy", data["depth"][i])
    return data


def test_load_render_set_reads_every_kind_in_view_order(tmp_path):
    cams = [make_camera(10.0, 0.0, res=RES), make_camera(-20.0, 120.0, res=RES), make_camera(40.0, 250.0, res=RES)]
    data = _write_folder(tmp_path / "r", cams)
    rs = load_render_set(tmp_path / "r")
    assert rs.res == RES and len(rs.cameras) == 3
    for got, want in zip(rs.cameras, cams):
        assert (got.elev, got.azim, got.radius, got.fov_deg, got.res) == (want.elev, want.azim, want.radius,
                                                                          want.fov_deg, want.res)
        np.testing.assert_allclose(got.cam_to_world(), want.cam_to_world(), atol=1e-12)
    assert rs.freestyle.shape == (3, 1, RES, RES) and rs.freestyle.dtype == torch.float32
    np.testing.assert_allclose(rs.freestyle[:, 0].numpy(), 1.0 - data["gray"] / 255.0, atol=1e-6)  # ink: 1 = line
    assert rs.surface.shape == (3, 3, RES, RES) and rs.surface.is_contiguous()
    np.testing.assert_allclose(rs.surface.permute(0, 2, 3, 1).numpy(), data["rgb"] / 255.0, atol=1e-6)
    assert rs.depth.dtype == torch.float32
    np.testing.assert_array_equal(rs.depth.numpy(), data["depth"])      # inf background kept
    assert torch.isinf(rs.depth[:, :4]).all()


def test_load_render_set_missing_kinds_are_none(tmp_path):
    cams = [make_camera(0.0, 0.0, res=RES)]
    data = _write_folder(tmp_path / "r", cams, kinds=("surface",))
    rs = load_render_set(tmp_path / "r")
    assert rs.freestyle is None and rs.depth is None
    np.testing.assert_allclose(rs.surface[0].permute(1, 2, 0).numpy(), data["rgb"][0] / 255.0, atol=1e-6)
    with pytest.raises(FileNotFoundError):
        load_render_set(tmp_path / "nothing")


def test_canny_ink_finds_a_known_step_edge():
    img = torch.cat([_step(col=20), _step(col=31)])
    ink = canny_ink(img)
    assert ink.shape == (2, 1, 48, 48) and ink.dtype == torch.float32
    assert set(torch.unique(ink).tolist()) == {0.0, 1.0}
    for v, col in enumerate((20, 31)):
        e = ink[v, 0].numpy() > 0
        cols = np.nonzero(e.any(axis=0))[0]
        assert cols.min() >= col - 1 and cols.max() <= col, cols   # on the step, nowhere else
        assert e.any(axis=1).mean() > 0.9                           # along (nearly) all of it
    assert canny_ink(torch.full((1, 3, 48, 48), 0.7)).sum() == 0     # a flat image has no edge


def test_canny_ink_thresholds_and_grey_weights():
    assert canny_ink(_step(lo=0.5, hi=0.55)).sum() == 0              # below the low threshold
    assert canny_ink(_step(lo=0.5, hi=0.7)).sum() > 0
    assert canny_ink(_step(lo=0.5, hi=0.7), high=0.5).sum() == 0      # a stricter high threshold drops it
    # luminance 0.299 R + 0.587 G + 0.114 B: the same step in green is an edge, in blue it is too faint
    assert canny_ink(_step(lo=0.3, hi=0.8, channels=(1,))).sum() > 0
    assert canny_ink(_step(lo=0.3, hi=0.8, channels=(2,))).sum() == 0


def test_stage2_line_targets_unite_freestyle_and_canny():
    cams = [make_camera(0.0, 0.0, res=48)]
    fs = torch.zeros(1, 1, 48, 48)
    fs[0, 0, 5, 3:40] = 0.6                                         # a grey Freestyle line, row 5
    surface = _step(col=30)
    edges = canny_ink(surface)
    assert edges.sum() > 0 and (edges[0, 0, 5:6] * (fs[0, 0, 5:6] > 0)).sum() <= 1  # they barely overlap
    out = stage2_line_targets(RenderSet(cams, fs, surface, None))
    assert out.shape == (1, 1, 48, 48)
    line, edge = fs > 0, edges > 0
    assert torch.equal(out > 0, line | edge)                          # the union of both supports ...
    assert (out[edge] == 1).all() and (out[line & ~edge] == 0.6).all()  # ... each with its own ink
    # the Canny parameters are passed on; no Freestyle -> the edges alone; no surface -> an error
    assert torch.equal(stage2_line_targets(RenderSet(cams, fs, surface, None), high=5.0), fs)
    assert torch.equal(stage2_line_targets(RenderSet(cams, None, surface, None)), edges)
    with pytest.raises(ValueError, match="surface"):
        stage2_line_targets(RenderSet(cams, fs, None, None))
