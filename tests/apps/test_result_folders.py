"""A result's own cache folders (pipeline.apps.result.RunResult.made_folder): found through the inputs every stage
folder recorded, from the run's final stage, even where the code now computes other keys."""

import json

import numpy as np
import torch

from pipeline.apps.result import RunResult
from pipeline.config import load_config
from pipeline.io.cache import stage_folder
from pipeline.mesh.load import mesh_content_hash


def test_made_folders_follow_the_recorded_inputs(tmp_path, monkeypatch):
    monkeypatch.setenv("WIR3D_CACHE", str(tmp_path / "cache"))
    mesh = tmp_path / "toy.obj"
    mesh.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    h = mesh_content_hash(mesh)
    chain = {("eval", "E1"): {"strokes": "S1", "render_novel": "N1"}, ("strokes", "S1"): {"polish": "P1"},
             ("polish", "P1"): {}, ("render_novel", "N1"): {}}
    for (stage, key), inputs in chain.items():
        f = stage_folder(h, stage, key)
        f.mkdir(parents=True)
        (f / "stage_info.json").write_text(json.dumps({"stage": stage, "key": key, "inputs": inputs}))
    run = RunResult(folder=tmp_path, curves=torch.zeros(0, 4, 3), stages=np.zeros(0), doc={}, center=[0, 0, 0],
                    scale=1.0, cfg=load_config("smoke"), mesh=str(mesh), key="E1")
    assert run.made_folder("render_novel") == stage_folder(h, "render_novel", "N1")
    assert run.made_folder("polish") == stage_folder(h, "polish", "P1")
    # a stage the chain does not reach: the folder the current code would use
    assert run.made_folder("clean") == run.stage_folder("clean")
    assert RunResult(folder=tmp_path, curves=torch.zeros(0, 4, 3), stages=np.zeros(0), doc={}, center=[0, 0, 0],
                     scale=1.0, cfg=load_config("smoke"), mesh=str(mesh)).made_folder("polish") == \
        run.stage_folder("polish")                               # no run key: no chain
