"""End to end on a smoke result: every export of Abstract read back, then Refine and Deform from the command line."""

from __future__ import annotations

import hashlib
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import REPO, shared_mesh


def luigi(task: str, args: list[str], cache: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    env = dict(os.environ, WIR3D_CACHE=str(cache))
    env.pop("WIR3D_VERBOSE", None)
    return subprocess.run([sys.executable, "-m", "luigi", "--module", "tasks", task, *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def smoke(tmp_path_factory, procedural_meshes):
    """One smoke result of spot: (result folder, cache folder, seconds). The 24 novel views are not
    rendered (their metrics are tested elsewhere; the SVG views need only their cameras)."""
    root = tmp_path_factory.mktemp("apps")
    out, cache = root / "spot", root / "cache"
    t0 = time.time()
    r = luigi("Abstract", ["--mesh", str(shared_mesh("spot")), "--preset", "smoke", "--out", str(out),
                           "--set", "eval.novel_views=false"], cache)
    assert r.returncode == 0, r.stderr[-3000:]
    return out, cache, time.time() - t0


def _original_curves(folder: Path) -> tuple[np.ndarray, dict]:
    doc = json.loads((folder / "curves.json").read_text())
    pts = np.asarray([c["points"] for c in doc["curves"]], dtype=np.float64)
    n = doc["normalization"]
    return pts * n["scale"] + np.asarray(n["center"]), doc


@pytest.mark.slow
def test_abstract_writes_every_export(smoke):
    import imageio.v2 as imageio
    import trimesh
    from PIL import Image

    from pipeline.export.blend import control_points, read_blend

    out, _, _ = smoke
    orig, doc = _original_curves(out)
    n = len(orig)
    cloud = trimesh.load(out / "curves.obj", process=False)
    assert len(cloud.vertices) == 64 * n
    assert np.allclose(cloud.vertices[::64], orig[:, 0], atol=1e-6)       # polylines start at P0, original frame
    ply = trimesh.load(out / "curves.ply", process=False)
    assert len(ply.entities) == n and np.allclose(ply.vertices[63::64], orig[:, 3], atol=1e-6)
    svgs = sorted((out / "svg").glob("*.svg"))
    assert len(svgs) == 24 and all(len(set(re.findall(r'data-curve="(\d+)"', s.read_text()))) == n for s in svgs)
    reader = imageio.get_reader(str(out / "turntable.mp4"), format="FFMPEG")
    try:
        assert reader.count_frames() == Image.open(out / "turntable.gif").n_frames == 12
    finally:
        reader.close()
    blend = read_blend(out / "curves.blend")
    assert len(blend["curves"]) == n and np.allclose(control_points(blend), orig, atol=1e-5)
    assert blend["meshes"] and blend["meshes"][0]["uv_layers"] == 1               # spot is textured
    page = (out / "viewer.html").read_text()
    assert '"skin":{"k":' in page and 'id="three-src"' in page and 'const t="170"' in page
    assert (out / "curves.json").stat().st_mtime_ns >= max(p.stat().st_mtime_ns for p in out.iterdir()
                                                            if p.is_file() and p.name not in (".wir3d-run.json", "report.html"))


def _face_keypoints(out: Path, cache: Path) -> list[list[float]]:
    """Two surface points on spot's face (the snout, most -z, and one up by the eye), original coordinates."""
    os.environ["WIR3D_CACHE"] = str(cache)
    try:
        from pipeline.apps.result import open_result

        run = open_result(out)
        d = np.load(run.stage_folder("clean") / "mesh.npz")
    finally:
        os.environ.pop("WIR3D_CACHE", None)
    V = d["vertices"]
    snout = V[np.argmin(V[:, 2])]
    eye = V[np.argmin(np.linalg.norm(V - (snout + [0.16, 0.3, 0.16]), axis=1))]
    return [(p * run.scale + np.asarray(run.center)).tolist() for p in (snout, eye)]


@pytest.mark.slow
def test_refine_adds_local_curves_in_a_new_folder(smoke, tmp_path):
    from pipeline.geometry.curves import evaluate

    out, cache, _ = smoke
    kp_file = tmp_path / "kp.json"
    kp_file.write_text(json.dumps(_face_keypoints(out, cache)))
    before = _digest(out)
    refined = tmp_path / "refined"
    args = ["--run", str(out), "--keypoints", str(kp_file), "--iterations", "20", "--out", str(refined)]
    t0 = time.time()
    r = luigi("Refine", args, cache)
    first = time.time() - t0
    assert r.returncode == 0, r.stderr[-3000:]
    assert _digest(out) == before                                               # the original is untouched
    doc = json.loads((refined / "curves.json").read_text())
    new = [c for c in doc["curves"] if c["stage"] == "refine"]
    source = json.loads((out / "curves.json").read_text())["curves"]
    assert len(new) == 12 and len(doc["curves"]) == 12 + len(source)
    # the run's curves as they were, texture-stroke marks included (spot has texture strokes)
    kept = [c for c in doc["curves"] if c["stage"] != "refine"]
    assert [c.get("texture") for c in kept] == [c.get("texture") for c in source]
    assert np.allclose([c["points"] for c in kept], [c["points"] for c in source], atol=1e-6)
    assert any(c.get("texture") for c in kept)
    kp = np.asarray(doc["keypoints"]["normalized"])
    assert [c["keypoint"] for c in new] == [0] * 6 + [1] * 6
    for c in new:
        pts = evaluate(torch.tensor([c["points"]], dtype=torch.float64), 64)[0].numpy()
        assert np.linalg.norm(pts - kp[c["keypoint"]], axis=1).max() <= 0.15
    assert np.allclose(doc["keypoints"]["points"], json.loads(kp_file.read_text()), atol=1e-9)
    for f in ("turntable.gif", "turntable.mp4", "curves.blend", "viewer.html", "curves.obj", "metrics.json"):
        assert (refined / f).is_file(), f
    m = json.loads((refined / "metrics.json").read_text())
    assert m["n_curves_refine"] == 12 and m["refine"]["n_views"] >= 1 and "done: " in r.stdout
    # a rerun into another folder reuses the cached optimisation (same curves, no new cache folder)
    folders = sorted(p.name for p in cache.glob("*/refine-*"))
    r2 = luigi("Refine", args[:-1] + [str(tmp_path / "again")], cache)
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert sorted(p.name for p in cache.glob("*/refine-*")) == folders and len(folders) == 1
    assert json.loads((tmp_path / "again" / "curves.json").read_text())["curves"] == doc["curves"]
    assert first < 60


@pytest.mark.slow
def test_deform_writes_the_mesh_and_refuses_bad_edits(smoke, tmp_path):
    import trimesh

    out, cache, _ = smoke
    orig, _ = _original_curves(out)
    edit = tmp_path / "lift.json"
    edit.write_text(json.dumps([{"curve": 0, "control_point": 1, "position": (orig[0, 1] + [0, 0.2, 0]).tolist()}]))
    r = luigi("Deform", ["--run", str(out), "--edit", str(edit), "--out", str(tmp_path / "deformed")], cache)
    assert r.returncode == 0, r.stderr[-3000:]
    mesh = trimesh.load(tmp_path / "deformed" / "deformed.obj", process=False)
    summary = json.loads((tmp_path / "deformed" / "deform.json").read_text())
    assert len(mesh.vertices) == summary["vertices"] and mesh.visual.uv is not None
    assert 0 < summary["moved_vertices"] < summary["vertices"] and summary["max_displacement"] <= 0.2 + 1e-9
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps([{"curve": 10_000, "control_point": 1, "position": [0, 0, 0]}]))
    r = luigi("Deform", ["--run", str(out), "--edit", str(bad)], cache)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode != 0 and len(lines) == 1 and lines[0].startswith("wir3d: error:"), r.stderr
    assert "curve must be an integer" in lines[0] and "Traceback" not in r.stderr + r.stdout
