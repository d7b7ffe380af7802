"""The Python API without a run: config keys as keyword arguments, the mistakes it raises before any work, and
a result folder read back in the mesh's own coordinates."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pipeline.errors import ConfigError, InputError, OutputError
from pipeline.geometry.frame import Frame
from wir3d import Result, abstract, load_result
from wir3d.api import overrides_text


def test_config_keys_as_keyword_arguments_become_the_text_of_set():
    from pipeline.config import parse_overrides

    text = overrides_text({"stage1__iterations": 400, "render.hidden_lines": False, "stage2.select_lams": [0.0, 10.0],
                           "run.encoder": "lines", "sdf.lr": 1e-4})
    assert parse_overrides(text) == {"stage1.iterations": 400, "render.hidden_lines": False,
                                     "stage2.select_lams": [0.0, 10.0], "run.encoder": "lines", "sdf.lr": 1e-4}
    with pytest.raises(ConfigError, match="cannot be passed"):
        overrides_text({"run.weights_dir": "/a folder/with spaces"})


@pytest.mark.parametrize("kwargs,kind,needle", [
    ({"mesh": "{tmp}/nope.obj"}, InputError, "not found"),
    ({"preset": "nope"}, ConfigError, "unknown preset"),
    ({"stage1__bogus": 1}, ConfigError, "stage1.bogus"),
    ({"curves": 0}, ConfigError, "n_curves"),
    ({"out": "{tmp}/a-file"}, OutputError, "existing file"),
])
def test_a_mistake_raises_its_user_error_kind_before_any_work(tmp_path, spot_path, monkeypatch, kwargs, kind, needle):
    monkeypatch.setenv("WIR3D_CACHE", str(tmp_path / "cache"))
    (tmp_path / "a-file").write_text("x")
    kw = {"mesh": str(spot_path), "preset": "smoke", **kwargs}
    kw = {k: v.format(tmp=tmp_path) if isinstance(v, str) else v for k, v in kw.items()}
    with pytest.raises(kind, match=needle):
        abstract(**kw)
    assert not (tmp_path / "cache").exists()


def test_a_result_folder_reads_back_in_the_mesh_coordinates(tmp_path):
    from pipeline.export.curves_json import write_result

    rng = np.random.default_rng(0)
    norm = rng.uniform(-1, 1, (5, 4, 3))
    frame = Frame(np.array([1.0, -2.0, 0.5]), 3.0, [[1, 0, 0], [0, 0, 1], [0, -1, 0]])  # a z-up file
    write_result(torch.tensor(norm, dtype=torch.float32), [1, 1, 2, 2, 2], frame, tmp_path)
    (tmp_path / "metrics.json").write_text(json.dumps({"line_f": 0.7, "warnings": ["a repair"]}))
    r = load_result(tmp_path)
    assert isinstance(r, Result) and r.curves.shape == (5, 4, 3) and r.curves.dtype == np.float64
    doc = json.loads((tmp_path / "curves.json").read_text())
    stored = np.asarray([c["points"] for c in doc["curves"]])
    np.testing.assert_allclose(r.curves, frame.to_original(stored), rtol=0, atol=1e-12)
    np.testing.assert_allclose(frame.to_normalized(r.curves), stored, atol=1e-12)
    assert sorted(r.stages.tolist()) == [1, 1, 2, 2, 2] and not r.texture.any()
    assert r.metrics["line_f"] == 0.7 and r.warnings == ["a repair"]
    with pytest.raises(InputError):
        load_result(tmp_path / "missing")
