"""run.device plumbing on the CPU: the device resolution, its one-line errors, and a stage run with
``device="cpu"`` that is exactly the run without one (CUDA itself: tests/cuda)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.config import StageConfig, load_config
from pipeline.errors import ConfigError, UserError
from pipeline.geometry.cameras import make_camera, project
from pipeline.geometry.curves import evaluate, random_walk_curves
from pipeline.losses.line import LineLoss
from pipeline.models.device import device_label, planned_device, resolve_device, use_amp
from pipeline.optimize.loop import StageInputs, optimize_stage
from pipeline.raster import rasterize_polylines


def test_device_resolution(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu") == resolve_device("cpu")
    assert planned_device("auto") == "cpu" and device_label("cpu") == "cpu"
    with pytest.raises(ConfigError) as e:
        resolve_device("cuda")
    assert "no CUDA device" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="unknown device"):
        resolve_device("gpu")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto").type == "cuda"
    assert use_amp(True, "cuda") and not use_amp(True, "cpu") and not use_amp(False, "cuda")


@pytest.mark.parametrize("key,value", [("run.device", "gpu"), ("render.device", "tpu"), ("sdf.backend", "fast"),
                                       ("stage1.init", "keypoints"), ("keypoints.count", 0)])
def test_bad_device_sdf_keypoint_values_are_config_errors(key, value):
    with pytest.raises(UserError, match=key.split(".")[0]):
        load_config("smoke", {key: value})


def test_a_stage_on_device_cpu_is_the_default_run():
    cams = [make_camera(15.0, 90.0 * i, res=48) for i in range(3)]
    g = torch.Generator().manual_seed(0)
    truth = random_walk_curves(torch.randn(3, 3, generator=g) * 0.3, 0.15, g)
    with torch.no_grad():
        targets = rasterize_polylines(project(evaluate(truth, 24), cams)[0], 48, 1.5)
    init = truth + 0.05 * torch.randn(truth.shape, generator=g)
    pts = np.random.default_rng(0).normal(size=(300, 3)) * 0.3
    cfg = StageConfig(iterations=20, lr=3e-3, val_every=10, checkpoint_every=10, n_val_views=2, samples_per_curve=16,
                      w_adherence=0.0)
    a = optimize_stage(StageInputs(cams, LineLoss(targets, levels=3), init, pts, width=1.5), cfg, seed=0, show_bar=False)
    loss = LineLoss(targets, levels=3).to("cpu")
    b = optimize_stage(StageInputs(cams, loss, init, pts, width=1.5, device="cpu"), cfg, seed=0, show_bar=False)
    assert torch.equal(a.curves, b.curves) and a.best_val == b.best_val
    assert b.curves.device.type == "cpu"
