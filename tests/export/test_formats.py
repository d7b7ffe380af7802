"""The export formats read back by other tools: OBJ / PLY polylines (trimesh), MP4 (imageio); SVG: test_svg.py."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pipeline.errors import InputError
from pipeline.export import EXPORTERS, ExportContext, export_result
from pipeline.export.curves_json import STAGE_REFINE, curves_document, read_curves_json, write_curves_json
from pipeline.export.polylines import SAMPLES, sample_polylines, write_obj, write_ply
from pipeline.export.turntable import write_turntable_gif
from pipeline.export.video import write_turntable_mp4
from pipeline.geometry.frame import Frame

CENTER, SCALE = [1.0, -2.0, 0.5], 3.0
FRAME = Frame(CENTER, SCALE)


def _curves(n: int = 3, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return 0.5 * torch.randn(n, 4, 3, generator=g, dtype=torch.float64).float()


def test_obj_polylines_read_back(tmp_path):
    """trimesh 5 reads an OBJ's vertices but not its ``l`` elements (a PointCloud), so those are parsed here."""
    import trimesh

    c = _curves()
    path = write_obj(c, [1, 2, 2], FRAME, tmp_path)
    expected = sample_polylines(c, FRAME)
    cloud = trimesh.load(path, process=False)
    assert np.allclose(cloud.vertices, expected.reshape(-1, 3), atol=1e-6)
    lines = [[int(i) - 1 for i in ln.split()[1:]] for ln in path.read_text().splitlines() if ln.startswith("l ")]
    assert lines == [list(range(i * SAMPLES, (i + 1) * SAMPLES)) for i in range(3)]
    # the ends of each polyline are P0 and P3 in original coordinates
    assert np.allclose(expected[:, 0], c[:, 0].double().numpy() * SCALE + CENTER, atol=1e-6)
    assert np.allclose(expected[:, -1], c[:, 3].double().numpy() * SCALE + CENTER, atol=1e-6)


def test_ply_edges_read_back_with_trimesh(tmp_path):
    import trimesh

    c = _curves(4, seed=1)
    path = write_ply(c, [1, 1, 2, STAGE_REFINE], FRAME, tmp_path)
    p = trimesh.load(path, process=False)
    assert isinstance(p, trimesh.path.Path3D)
    expected = sample_polylines(c, FRAME).reshape(-1, 3)
    assert np.allclose(p.vertices, expected, atol=1e-6)
    edges = np.concatenate([e.nodes for e in p.entities])
    assert len(edges) == 4 * (SAMPLES - 1)
    assert set(map(tuple, edges.tolist())) == {(i * SAMPLES + j, i * SAMPLES + j + 1)
                                               for i in range(4) for j in range(SAMPLES - 1)}


def test_turntable_mp4_has_the_gif_frames(tmp_path):
    import imageio.v2 as imageio

    ink = torch.zeros(7, 1, 40, 40)
    ink[:, :, 10:30, 18:22] = 1.0
    for i in range(7):  # frames must differ: the GIF writer merges identical consecutive frames
        ink[i, :, 2:6, 2 + 4 * i:5 + 4 * i] = 1.0
    write_turntable_gif(tmp_path / "turntable.gif", ink, torch.ones(7, 3, 40, 40))
    path = write_turntable_mp4(_curves(), [1, 1, 2], FRAME, tmp_path)
    reader = imageio.get_reader(str(path), format="FFMPEG")
    try:
        assert reader.count_frames() == 7
        frame = reader.get_data(0)
    finally:
        reader.close()
    assert frame.shape[0] % 16 == 0 and frame.shape[1] % 16 == 0 and frame.shape[1] >= 80
    assert frame[12:28, 19:21].mean() < 100 and frame[:, 50:].mean() > 200  # the stroke, the white target


def test_curves_json_refine_stage_and_extra_fields(tmp_path):
    a, b = _curves(2), _curves(1, seed=3)
    doc = curves_document([(1, a), (STAGE_REFINE, b)], FRAME, extra={"keypoints": {"points": [[0, 0, 0]]}},
                          curve_extra=[{}, {}, {"keypoint": 0}])
    write_curves_json(tmp_path / "curves.json", doc)
    raw = json.loads((tmp_path / "curves.json").read_text())
    assert [c["stage"] for c in raw["curves"]] == [1, 1, "refine"]
    assert raw["curves"][2]["keypoint"] == 0 and raw["keypoints"] == {"points": [[0, 0, 0]]}
    curves, stages, _ = read_curves_json(tmp_path / "curves.json")
    assert stages.tolist() == [1, 1, STAGE_REFINE] and torch.allclose(curves, torch.cat([a, b]), atol=1e-6)
    with pytest.raises(ValueError, match="replace a standard field"):
        curves_document([(1, a)], FRAME, extra={"curves": []})


def test_export_result_writes_curves_json_last(tmp_path, monkeypatch):
    order: list[str] = []
    for name in list(EXPORTERS):
        def record(*args, _name=name, **kw):
            order.append(_name)
            return None
        monkeypatch.setitem(EXPORTERS, name, record)
    export_result(_curves(), [1, 1, 2], FRAME, tmp_path, context=ExportContext())
    assert order[-1] == "curves.json" and sorted(order) == sorted(EXPORTERS)
    with pytest.raises(ValueError, match="unknown export format"):
        export_result(_curves(), [1, 1, 2], FRAME, tmp_path, ["curves.xyz"], context=ExportContext())


def test_exports_of_a_rotated_file_are_in_its_own_coordinates(tmp_path):
    """A z-up file (``mesh.up = z``): curves.obj / .ply points and curves.json's map are the file's coordinates."""
    frame = Frame.for_up(CENTER, SCALE, "z")
    c = _curves()
    y_up = sample_polylines(c, FRAME)                       # the same curves of the y-up frame
    pts = sample_polylines(c, frame)
    assert np.allclose(pts[..., [0, 2, 1]] * [1, 1, -1], y_up, atol=1e-12)   # original = R.T y-up: (x, y, z) -> (x, -z, y)
    obj = write_obj(c, [1, 2, 2], frame, tmp_path)
    v = np.array([[float(x) for x in ln.split()[1:]] for ln in obj.read_text().splitlines() if ln.startswith("v ")])
    assert np.allclose(v, pts.reshape(-1, 3), atol=1e-6)
    write_curves_json(tmp_path / "curves.json", curves_document([(1, c)], frame))
    back, _, doc = read_curves_json(tmp_path / "curves.json")
    assert doc["normalization"]["rotation"] == [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]
    assert np.allclose(Frame.from_dict(doc["normalization"]).to_original(back), frame.to_original(c), atol=1e-6)
    doc["normalization"]["rotation"] = [[1, 0, 0], [0, 1, 0], [0, 0, -1]]   # a mirror is no rotation
    write_curves_json(tmp_path / "bad.json", doc)
    with pytest.raises(InputError, match="proper 3x3 rotation"):
        read_curves_json(tmp_path / "bad.json")
