import json

import numpy as np
import pytest
import torch
from PIL import Image

from pipeline.geometry.cameras import make_camera
from pipeline.errors import UserError
from pipeline.export.curves_json import curves_document, read_curves_json, write_curves_json
from pipeline.export.turntable import write_turntable_gif
from pipeline.render.curves import render_curves
from pipeline.geometry.frame import Frame


def test_curves_json_roundtrip_and_original_frame(tmp_path):
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(3, 4, 3, generator=g), torch.randn(2, 4, 3, generator=g)
    center, scale = [1.0, -2.0, 0.5], 3.0
    doc = curves_document([(1, a), (2, b)], Frame(center, scale))
    write_curves_json(tmp_path / "curves.json", doc)
    raw = json.loads((tmp_path / "curves.json").read_text())
    assert raw["format"] == "wir3d-curves" and raw["version"] == 1 and raw["frame"] == "normalized"
    assert raw["normalization"] == {"center": center, "scale": scale}
    assert [c["stage"] for c in raw["curves"]] == [1, 1, 1, 2, 2]
    curves, stages, _ = read_curves_json(tmp_path / "curves.json")
    assert torch.allclose(curves, torch.cat([a, b]), atol=1e-6) and stages.tolist() == [1, 1, 1, 2, 2]
    original = np.asarray(raw["curves"][0]["points"]) * scale + np.asarray(center)
    assert np.allclose(original, a[0].numpy() * scale + np.asarray(center), atol=1e-5)


def test_read_curves_json_errors(tmp_path):
    with pytest.raises(UserError, match="not found"):
        read_curves_json(tmp_path / "none.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(UserError, match="not valid JSON"):
        read_curves_json(tmp_path / "bad.json")
    (tmp_path / "other.json").write_text('{"format": "svg"}')
    with pytest.raises(UserError, match="not a wir3d-curves"):
        read_curves_json(tmp_path / "other.json")


def test_turntable_gif_frames_and_panels(tmp_path):
    cams = [make_camera(15, 30 * i, res=256) for i in range(5)]   # stroke 1.5 px at 256
    curves = torch.tensor([[[-0.5, 0, 0], [-0.2, 0.3, 0], [0.2, 0.3, 0], [0.5, 0, 0]]])
    ink = render_curves(curves, cams)
    assert ink.shape == (5, 1, 256, 256) and float(ink.max()) > 0.9
    write_turntable_gif(tmp_path / "t.gif", ink, torch.ones(5, 3, 256, 256))
    im = Image.open(tmp_path / "t.gif")
    assert im.n_frames == 5 and im.size == (512, 256)
    frame = np.asarray(im.convert("L"))
    assert frame[:, :256].min() < 100        # curves drawn on the left (palette-quantised)
    assert frame[20:, 256:].min() > 240      # the white target on the right
