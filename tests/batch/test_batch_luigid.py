"""Batch end to end (smoke preset, tiny meshes): two worker processes sharing one dataset through a central
luigid on 127.0.0.1, their reports in headless Chromium, then a mesh that fails without stopping the others
and a rerun that redoes only it. The tests of this module share one batch folder and run in order."""

from __future__ import annotations

import csv
import json
import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from conftest import REPO
from pipeline.report.browser import page_problems

pytestmark = pytest.mark.slow

SET = ("stage1.iterations=10 stage2.iterations=5 views.res=64 eval.res=64 eval.n_surface=5000 "
       "eval.turntable_views=2 eval.turntable_res=48")
MESHES = ("box", "cyl", "sphere")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _api(port: int, what: str) -> dict:
    with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/{what}", timeout=5) as r:
        return json.loads(r.read())["response"]


def _write_dataset(ds: Path) -> None:
    import trimesh

    ds.mkdir()
    trimesh.creation.box(extents=(1.0, 0.6, 0.4)).export(ds / "box.ply")
    trimesh.creation.cylinder(radius=0.4, height=1.0, sections=12).export(ds / "cyl.off")
    trimesh.creation.icosphere(subdivisions=2).export(ds / "sphere.obj")
    (ds / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")  # no faces: rejected


def _batch_cmd(ds: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "luigi", "--module", "tasks", "Batch", "--dataset", str(ds), "--preset", "smoke",
            "--out", str(out), "--set", SET, "--workers", "1"]


def _stage_infos(cache: Path) -> dict[str, int]:
    return {str(p.parent.relative_to(cache)): p.stat().st_mtime_ns for p in cache.glob("*/*/stage_info.json")}


def _summary(out: Path) -> dict[str, dict]:
    return {r["mesh"]: r for r in csv.DictReader((out / "summary.csv").open()) if r["status"] != "aggregate"}


@pytest.fixture(scope="module")
def central(tmp_path_factory):
    root = tmp_path_factory.mktemp("central")
    ds, out, cache = root / "ds", root / "out", root / "cache"
    _write_dataset(ds)
    (root / "logs").mkdir()
    port = _free_port()
    luigid = subprocess.Popen([str(Path(sys.executable).parent / "luigid"), "--address", "127.0.0.1", "--port",
                               str(port), "--state-path", str(root / "state.pickle"), "--logdir", str(root / "logs")],
                              cwd=root, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.time() + 30
        while True:
            try:
                _api(port, "worker_list")
                break
            except OSError:
                assert time.time() < deadline and luigid.poll() is None, "luigid did not start"
                time.sleep(0.3)
        # luigi.cfg (repository root) selects the local scheduler; this file, read after it, turns it off. A
        # worker that stops while the other still runs the last tasks is not a failure (already_running, not_run).
        cfg = root / "central.cfg"
        cfg.write_text("[core]\nlocal_scheduler = false\n\n[retcode]\nalready_running = 0\nnot_run = 0\n")
        env = dict(os.environ, WIR3D_CACHE=str(cache), LUIGI_CONFIG_PATH=str(cfg))
        env.pop("WIR3D_VERBOSE", None)
        cmd = _batch_cmd(ds, out) + ["--scheduler-host", "127.0.0.1", "--scheduler-port", str(port), "--no-lock"]
        t0 = time.time()
        logs = [open(root / f"worker{i}.log", "w+") for i in (1, 2)]
        procs = [subprocess.Popen(cmd, cwd=REPO, env=env, stdout=f, stderr=subprocess.STDOUT) for f in logs]
        rcs = [p.wait(timeout=300) for p in procs]
        wall = time.time() - t0
        workers = _api(port, "worker_list")  # workers stay listed for a minute after they stop
        texts = []
        for f in logs:
            f.seek(0)
            texts.append(f.read())
            f.close()
        yield {"root": root, "ds": ds, "out": out, "cache": cache, "rcs": rcs, "logs": texts, "wall": wall,
               "pids": {p.pid for p in procs}, "workers": workers}
    finally:
        luigid.terminate()
        try:
            luigid.wait(timeout=10)
        except subprocess.TimeoutExpired:
            luigid.kill()
            luigid.wait()


def test_two_workers_share_one_dataset_through_luigid(central):
    c = central
    assert c["rcs"] == [0, 0], "\n".join(t[-2000:] for t in c["logs"])
    done = [line for t in c["logs"] for line in t.splitlines() if line.startswith("wir3d: done:")]
    for m in MESHES:  # every mesh finished exactly once, by one of the two workers
        assert sum(f"/out/{m}:" in line for line in done) == 1, done
    assert len(done) == 3
    assert {w["pid"] for w in c["workers"]} == c["pids"], c["workers"]  # the scheduler saw both workers
    ran = {json.loads(p.read_text())["pid"] for p in (c["out"] / ".batch").glob("*/*.json")}
    assert ran == c["pids"], "both workers ran stages"
    # One folder per stage per mesh in the shared cache, no temporaries or checkpoints left.
    folders = [p for p in c["cache"].glob("*/*") if p.is_dir()]
    stages = [p.name.rsplit("-", 1)[0] for p in folders]
    assert all(stages.count(s) == 3 for s in set(stages)) and {"clean", "stage1", "stage2", "eval"} <= set(stages)
    assert not list(c["cache"].glob("*/.*")) and not list(c["cache"].glob("*/*.ckpt"))
    rows = _summary(c["out"])
    assert {m: r["status"] for m, r in rows.items()} == {"bad": "rejected", "box": "ok", "cyl": "ok", "sphere": "ok"}
    assert "no faces" in rows["bad"]["reason"]
    for m in MESHES:
        r = rows[m]
        assert float(r["coverage"]) > 0 and float(r["line_f"]) >= 0 and float(r["seconds_total"]) > 0
        assert float(r["seconds_stage1"]) > 0 and float(r["peak_rss_mb"]) > 100
        assert (c["out"] / m / "report.html").is_file()
    md = (c["out"] / "summary.md").read_text()
    assert "4 meshes: 3 ok, 1 rejected, 0 failed, 0 pending" in md and "## Mean and median over the 3 ok" in md


def test_report_and_index_in_chromium(central):
    root = central["root"]
    assert page_problems(central["out"] / "sphere" / "report.html", root / "report.png", (1280, 2400)) == []
    assert page_problems(central["out"] / "index.html", root / "index.png", (1280, 1000)) == []


def test_a_failing_mesh_does_not_stop_the_others_and_a_rerun_redoes_only_it(central, monkeypatch):
    import trimesh

    from pipeline.config import parse_overrides
    from pipeline.io.cache import stage_folder
    from pipeline.stages import keys_for
    from tasks import resolve_run

    c = central
    mesh = c["ds"] / "capsule.stl"
    trimesh.creation.capsule(height=0.8, radius=0.3, count=[8, 8]).export(mesh)
    monkeypatch.setenv("WIR3D_CACHE", str(c["cache"]))
    cfg, ext, _, _ = resolve_run(str(mesh), "smoke", parse_overrides(SET), "")
    # An empty render_train folder looks complete to luigi, so the stage reading it (stage I, or the line
    # evidence where the preset uses it) fails for this mesh.
    keys = keys_for(cfg, ext)
    broken = stage_folder(ext["mesh"], "render_train", keys["render_train"])
    broken.mkdir(parents=True)
    before = _stage_infos(c["cache"])
    env = dict(os.environ, WIR3D_CACHE=str(c["cache"]))
    env.pop("LUIGI_CONFIG_PATH", None)
    r = subprocess.run(_batch_cmd(c["ds"], c["out"]), cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode != 0  # a failed mesh makes the batch fail ...
    rows = _summary(c["out"])  # ... but the summary is written and the other meshes stay done
    why = rows["capsule"]["reason"]
    assert rows["capsule"]["status"] == "failed" and "FileNotFoundError" in why and "render_train" in why, why
    assert why.split(":")[0] in keys  # "<stage>: <error>"
    assert all(rows[m]["status"] == "ok" for m in MESHES) and rows["bad"]["status"] == "rejected"
    assert "done:" not in r.stdout and all(before[k] == v for k, v in _stage_infos(c["cache"]).items() if k in before)
    mid = _stage_infos(c["cache"])  # the failed mesh's clean and render folders were made and are kept
    shutil.rmtree(broken)
    r = subprocess.run(_batch_cmd(c["ds"], c["out"]), cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    done = [line for line in r.stdout.splitlines() if line.startswith("wir3d: done:")]
    assert len(done) == 1 and "/out/capsule:" in done[0], r.stdout  # only the mesh that failed
    after = _stage_infos(c["cache"])
    assert all(after[k] == v for k, v in mid.items()), "a finished stage was redone"
    assert {k.split("/")[1].rsplit("-", 1)[0] for k in set(after) - set(mid)} == set(keys) - {
        "clean", "render_novel", "render_turntable", "sdf"}  # independent of render_train: made before the failure, kept
    rows = _summary(c["out"])
    assert rows["capsule"]["status"] == "ok" and (c["out"] / "capsule" / "report.html").is_file()
    assert "5 meshes: 4 ok, 1 rejected" in (c["out"] / "summary.md").read_text()
    r = subprocess.run(_batch_cmd(c["ds"], c["out"]), cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "wir3d: " not in r.stdout  # nothing left to do
