"""``--up``: a file whose up axis is not +Y, from the command line."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, up_pair
from pipeline.geometry.frame import Frame, up_rotation

LUIGI = [sys.executable, "-m", "luigi", "--module", "tasks"]
#: the smoke preset, cheaper still: no novel views, no final choice or polish, small images, a 4-frame turntable
CHEAP = ("eval.novel_views=false eval.turntable_views=4 stage1.iterations=20 stage2.iterations=20 "
         "stage2.polish_steps=0 stage2.select_lams=[] stage2.select_swaps=0 views.res=64 eval.res=64 "
         "eval.turntable_res=48 eval.n_surface=5000 stage1.init_surface_points=500 stage2.init_surface_points=500")


def _env(cache: Path) -> dict:
    env = dict(os.environ, WIR3D_CACHE=str(cache))
    env.pop("WIR3D_VERBOSE", None)
    return env


@pytest.mark.parametrize("task,up", [("Abstract", "-w"), ("Batch", "zz")])
def test_bad_up_axis_is_one_line_before_any_work(tmp_path, spot_path, task, up):
    where = ["--mesh", str(spot_path)] if task == "Abstract" else ["--dataset", str(spot_path.parent)]
    r = subprocess.run(LUIGI + [task, *where, "--preset", "smoke", "--out", str(tmp_path / "o"), f"--up={up}"],
                       cwd=REPO, env=_env(tmp_path / "cache"), capture_output=True, text=True, timeout=120)
    assert r.returncode != 0
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("wir3d: error:"), r.stderr
    assert "mesh.up" in lines[0] and f"'{up}'" in lines[0] and "x, y, z, -x, -y, -z" in lines[0]
    assert "Traceback" not in r.stderr + r.stdout
    assert not (tmp_path / "cache").exists() or not any((tmp_path / "cache").iterdir())


def test_batch_passes_up_to_every_mesh(tmp_path):
    from tasks.batch import Batch

    y_file, _ = up_pair(tmp_path / "ds", "z")
    (name, _, task), = Batch(dataset=str(y_file.parent), preset="smoke", out=str(tmp_path / "o"), up="-x").items
    cfg, _ = task.resolved
    assert task.up == "-x" and cfg.mesh.up == "-x"


def _points(folder: Path) -> tuple[np.ndarray, Frame]:
    doc = json.loads((folder / "curves.json").read_text())
    return np.asarray([c["points"] for c in doc["curves"]], dtype=np.float64), Frame.from_dict(doc["normalization"])


def _obj_vertices(path: Path) -> np.ndarray:
    return np.array([[float(x) for x in ln.split()[1:]] for ln in path.read_text().splitlines() if ln.startswith("v ")])


@pytest.mark.slow
def test_up_z_gives_the_curves_of_the_y_up_copy_in_file_coordinates(tmp_path):
    """A z-up file with ``--up z`` and its y-up copy: the same curves, each in its own file's coordinates."""
    y_file, z_file = up_pair(tmp_path / "meshes", "z")
    runs = {}
    for name, mesh, extra in (("y", y_file, []), ("z", z_file, ["--up", "z"])):  # side by side: 2 x 1 thread
        cmd = LUIGI + ["Abstract", "--mesh", str(mesh), "--preset", "smoke", "--out", str(tmp_path / name),
                       "--set", CHEAP, *extra]
        runs[name] = subprocess.Popen(cmd, cwd=REPO, env=_env(tmp_path / f"cache-{name}"), stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True)
    for name, p in runs.items():
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, (name, err[-3000:])
    R = up_rotation("z")
    (py, fy), (pz, fz) = _points(tmp_path / "y"), _points(tmp_path / "z")
    assert "rotation" not in json.loads((tmp_path / "y" / "curves.json").read_text())["normalization"]
    assert np.array_equal(fz.matrix, R)
    assert py.shape == pz.shape and len(py) > 0
    # file coordinates: the z-up file's are the y-up copy's turned by R.T
    assert np.abs(fz.to_original(pz) - fy.to_original(py) @ R).max() < 1e-5
    # the exports too: curves.obj is in each file's own coordinates
    oy, oz = _obj_vertices(tmp_path / "y" / "curves.obj"), _obj_vertices(tmp_path / "z" / "curves.obj")
    assert np.abs(oz - oy @ R).max() < 1e-5
    # the detected keypoints are recorded in file coordinates as well
    ky = np.asarray(json.loads((tmp_path / "y" / "keypoints.json").read_text())["points"])
    kz = np.asarray(json.loads((tmp_path / "z" / "keypoints.json").read_text())["points"])
    assert len(kz) and np.abs(kz - ky @ R).max() < 1e-5
    meta = json.loads(next((tmp_path / "cache-z").glob("*/clean-*/mesh_meta.json")).read_text())
    assert meta["up"] == "z" and np.array_equal(meta["rotation"], R)
