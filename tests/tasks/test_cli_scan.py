"""A scan as it comes, from the command line: its floaters are removed and counted in metrics.json."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from conftest import REPO
from pipeline.mesh.fixtures import scan_like

LUIGI = [sys.executable, "-m", "luigi", "--module", "tasks"]
CHEAP = ("eval.novel_views=false eval.turntable_views=4 stage1.iterations=20 stage2.iterations=20 "
         "stage2.polish_steps=0 stage2.select_swaps=0 views.res=64 eval.res=64 eval.turntable_res=48 "
         "eval.n_surface=5000 stage1.init_surface_points=500 stage2.init_surface_points=500")


@pytest.mark.slow
def test_a_scans_floaters_are_removed_and_reported_in_metrics_json(tmp_path):
    mesh, made = scan_like(tmp_path / "mesh", n_floaters=30)
    env = dict(os.environ, WIR3D_CACHE=str(tmp_path / "cache"))
    r = subprocess.run(LUIGI + ["Abstract", "--mesh", str(mesh), "--preset", "smoke", "--out", str(tmp_path / "o"),
                                "--set", CHEAP], cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stderr.count("removed 30 floaters") == 1           # one warning line
    m = json.loads((tmp_path / "o" / "metrics.json").read_text())
    fl = m["mesh"]["floaters"]
    assert fl["removed"] == made["floaters"] and fl["faces"] == made["floater_faces"]
    assert m["mesh"]["holes"]["holes"] == 1
    assert sum("floaters" in w for w in m["warnings"]) == 1
