"""Reading a render folder for the evidence stage (pipeline.evidence.renders) and build_evidence on it."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from pipeline.evidence.renders import (load_cameras, load_depth, load_line_ink, load_surface, load_visible_ink,
                                       visible_line_kind)
from pipeline.evidence.stability import build_evidence
from pipeline.geometry.cameras import make_camera

RES = 32


def fake_render(folder, kinds, hidden_lines=True, n=2):
    cams = [make_camera(10.0, 90.0 * i, res=RES) for i in range(n)]
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "cameras.json").write_text(json.dumps({"cameras": [c.to_dict() for c in cams],
                                                     "settings": {"res": RES, "hidden_lines": hidden_lines},
                                                     "kinds": list(kinds)}))
    gray = np.full((RES, RES), 255, np.uint8)
    gray[10, 5:25] = 0                          # a black line
    gray[12, 5:25] = 128                        # a grey one: ink 127/255
    for k in kinds:
        (folder / k).mkdir(exist_ok=True)
        for i in range(n):
            if k == "depth":
                d = np.full((RES, RES), np.inf, np.float32)
                d[4:28, 4:28] = 2.0
                np.save(folder / k / f"{i:04d}.npy", d)
            elif k == "surface":
                Image.fromarray(np.full((RES, RES, 3), 200, np.uint8)).save(folder / k / f"{i:04d}.png")
            else:
                Image.fromarray(gray).save(folder / k / f"{i:04d}.png")
    return cams


def test_loaders(tmp_path):
    cams = fake_render(tmp_path / "r", ("freestyle", "depth", "surface", "freestyle_visible"))
    assert load_cameras(tmp_path / "r") == cams
    ink = load_visible_ink(tmp_path / "r")
    assert ink.shape == (2, 1, RES, RES) and ink.dtype == np.float32
    assert ink[0, 0, 10, 5] == 1.0 and ink[0, 0, 0, 0] == 0.0
    assert abs(ink[0, 0, 12, 5] - (1 - 128 / 255)) < 1e-6
    assert np.array_equal(load_line_ink(tmp_path / "r", "freestyle"), ink)
    d = load_depth(tmp_path / "r")
    assert d.shape == (2, RES, RES) and np.isinf(d[0, 0, 0]) and d[0, 10, 10] == 2.0
    s = load_surface(tmp_path / "r")
    assert s.shape == (2, 3, RES, RES) and abs(s.max() - 200 / 255) < 1e-6
    assert visible_line_kind(tmp_path / "r") == "freestyle_visible"


def test_which_lines_are_visible(tmp_path):
    fake_render(tmp_path / "vis", ("freestyle", "depth"), hidden_lines=False)
    assert visible_line_kind(tmp_path / "vis") == "freestyle"
    fake_render(tmp_path / "hid", ("freestyle", "depth"), hidden_lines=True)
    with pytest.raises(ValueError, match="freestyle_visible"):
        visible_line_kind(tmp_path / "hid")
    with pytest.raises(ValueError, match="freestyle_visible"):
        build_evidence(tmp_path / "hid")
    with pytest.raises(FileNotFoundError):
        load_cameras(tmp_path / "nowhere")
    (tmp_path / "vis" / "depth" / "0001.npy").unlink()
    with pytest.raises(FileNotFoundError, match="missing"):
        load_depth(tmp_path / "vis")


def test_build_evidence_on_a_folder(tmp_path):
    fake_render(tmp_path / "r", ("depth", "freestyle_visible"))
    ev = build_evidence(tmp_path / "r", voxel=0)
    # The black line (20 px) of both views is lifted; the grey one (ink 0.5) is not a line pixel.
    assert len(ev["points"]) == 40 and set(ev["view"].tolist()) == {0, 1}
    ev2 = build_evidence(tmp_path / "r", voxel=0, threshold=0.4)
    assert len(ev2["points"]) == 80
