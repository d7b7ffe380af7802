"""The neural SDF: Fourier matrix saved as a buffer (exact reload in a new process), fit quality, signed vs
unsigned targets, the FitSDF stage and the adherence backends it feeds."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
import trimesh

from pipeline.config import load_config
from pipeline.config.schema import KeypointsConfig, SdfConfig, field_docs
from pipeline.geometry.distance import MeshDistance, NeuralDistance
from pipeline.models.sdf import SDFNet, band_points, fit_sdf, load_sdf, predict, save_sdf, training_points

SMALL = dict(n_features=16, scale=1.0, hidden=32, layers=2, steps=300, batch=1024, lr=5e-3, train_points=20000,
             eval_points=2000)


def _sphere():
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.8)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_fourier_matrix_is_a_saved_buffer(tmp_path):
    net = SDFNet(8, 5.0, 16, 2, seed=3)
    sd = net.state_dict()
    assert "features.B" in sd and sd["features.B"].shape == (3, 8)
    assert all(not p is net.features.B for p in net.parameters())
    norms = sd["features.B"].norm(dim=0)
    assert torch.all(norms[1:] >= norms[:-1])  # sorted by frequency
    save_sdf(tmp_path / "m.pt", net, {"kind": "signed"})
    again = load_sdf(tmp_path / "m.pt")
    assert torch.equal(again.features.B, net.features.B)
    assert not torch.equal(SDFNet(8, 5.0, 16, 2, seed=4).features.B, net.features.B)


@pytest.mark.slow
def test_a_saved_model_reloads_exactly_in_a_new_process(tmp_path):
    V, F = _sphere()
    model, _ = fit_sdf(V, F, MeshDistance(V, F), **dict(SMALL, steps=30))
    save_sdf(tmp_path / "sdf.pt", model)
    q = np.random.default_rng(1).uniform(-1, 1, (500, 3)).astype(np.float32)
    np.save(tmp_path / "q.npy", q)
    code = ("import sys, numpy as np, torch; torch.set_num_threads(1); from pipeline.models.sdf import load_sdf, predict; "
            "d = sys.argv[1]; np.save(d + '/p.npy', predict(load_sdf(d + '/sdf.pt'), np.load(d + '/q.npy')))")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert np.array_equal(np.load(tmp_path / "p.npy"), predict(model, q)), "bit-identical in a new process"


def test_fit_on_a_closed_mesh_is_signed_and_accurate():
    V, F = _sphere()
    model, meta = fit_sdf(V, F, MeshDistance(V, F), **SMALL)
    assert meta["kind"] == "signed" == model.kind
    assert meta["fit_error"] < 0.01, meta
    d = predict(model, np.array([[0.0, 0.0, 0.7], [0.0, 0.0, 0.95]]))  # true: -0.1 inside, 0.15 outside
    assert d[0] < -0.05 and d[1] > 0.07
    for key in ("seconds", "train_seconds", "eval_points", "eval_band", "parameters", "device"):
        assert key in meta


def test_fit_on_an_open_mesh_is_unsigned():
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.8)
    keep = m.triangles_center[:, 1] < 0.4  # cut the cap off: a bowl with a boundary
    V, F = np.asarray(m.vertices), np.asarray(m.faces)[keep]
    md = MeshDistance(V, F)
    assert md.kind == "unsigned"
    model, meta = fit_sdf(V, F, md, **SMALL)
    assert meta["kind"] == "unsigned" and meta["fit_error"] < 0.02
    assert predict(model, np.array([[0.0, -0.5, 0.0]]))[0] > 0.15  # 0.3 above the bowl's bottom, not "inside"


def test_training_and_held_out_points():
    V, F = _sphere()
    p = training_points(V, F, 10000, (0.01, 0.05), 0.2, seed=0)
    assert p.shape == (10000, 3) and p.dtype == np.float32
    md = MeshDistance(V, F)
    near = np.abs(md.distance(p[:8000]))
    assert np.median(near) < 0.05 and (np.abs(p[8000:]) <= 1.1).all()
    b = band_points(V, F, 3000, 0.05, seed=1)
    assert (md.distance(b) <= 0.05 + 1e-6).all()


def _clean_folder(tmp_path, V, F):
    d = tmp_path / "clean"
    d.mkdir()
    np.savez(d / "mesh.npz", vertices=V, faces=F)
    (d / "mesh_meta.json").write_text(json.dumps({"normalization": {"center": [0.0, 0.0, 0.0], "scale": 1.0}}))
    return d


def test_fit_sdf_stage_and_the_adherence_backends(tmp_path):
    from pipeline.stages.registry import StageContext
    from pipeline.stages.sdf import STAGE, adherence_distance, read_sdf_meta

    V, F = _sphere()
    cfg = load_config("smoke", {"sdf.steps": 300, "sdf.train_points": 20000, "sdf.eval_points": 500, "sdf.lr": 0.005,
                                "sdf.hidden": 32, "sdf.n_features": 16, "sdf.feature_scale": 1.0, "run.device": "cpu"})
    out = tmp_path / "sdf"
    out.mkdir()
    summary = STAGE.run(StageContext(cfg=cfg, out=out, inputs={"clean": _clean_folder(tmp_path, V, F)}))
    meta = read_sdf_meta(out)
    assert summary["kind"] == meta["kind"] == "signed" and meta["boundary_edges"] == 0
    assert json.loads((out / "sdf_meta.json").read_text())["fit_error"] == meta["fit_error"]
    exact, info = adherence_distance("auto", V, F, out, "cpu")
    assert isinstance(exact, MeshDistance) and info == {"sdf_backend": "exact", "sdf_kind": "signed",
                                                        "sdf_fit_error": meta["fit_error"]}
    neural, info = adherence_distance("neural", V, F, out, "cpu")
    assert isinstance(neural, NeuralDistance) and info["sdf_backend"] == "neural"
    q = torch.tensor([[0.0, 0.0, 0.9]])
    assert abs(float(neural(q)) - float(exact(q))) < 0.05


def test_sdf_and_keypoint_fields_are_documented():
    for cls in (SdfConfig, KeypointsConfig):
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            assert docs.get(f.name), f"{cls.__name__}.{f.name} has no docstring"
    cpu, paper = load_config("cpu"), load_config("paper")
    assert (paper.sdf.n_features, paper.sdf.feature_scale, paper.sdf.hidden, paper.sdf.layers) == (256, 5.0, 515, 3)
    assert paper.sdf.steps == 20000 and paper.keypoints.clip_model == "RN50x16" and paper.keypoints.count == 20
    # the cpu preset fits no neural SDF on a CPU (the exact distance); on CUDA it fits the paper's
    assert cpu.sdf.backend == "auto" and cpu.run.device == "auto" and cpu.sdf == paper.sdf
