"""The command line as a user meets it: bad input, the smoke run, kill-and-resume."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO

LUIGI = [sys.executable, "-m", "luigi", "--module", "tasks", "Abstract"]


def run_cli(args: list[str], cache: Path, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ, WIR3D_CACHE=str(cache))
    env.pop("WIR3D_VERBOSE", None)
    return subprocess.run(LUIGI + args, cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout, **kw)


def _write(p: Path, text: str | bytes) -> Path:
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    return p


def _bad_inputs(tmp: Path) -> dict[str, tuple[Path, str]]:
    tri = "v 0 0 0\nv 1 0 0\nv 0 1 0\n"
    d = tmp / "a_directory.obj"
    d.mkdir()
    return {
        "missing": (tmp / "nope.obj", "not found"),
        "directory": (d, "not a file"),
        "garbage": (_write(tmp / "garbage.obj", os.urandom(3000)), "not a text OBJ file"),
        "empty": (_write(tmp / "empty.obj", ""), "is empty"),
        "no_faces": (_write(tmp / "points.obj", tri), "no faces"),
        "nan": (_write(tmp / "nan.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\n"), "non-finite"),
        "bad_index": (_write(tmp / "index.obj", tri + "f 1 2 9\n"), "references a vertex outside 1..3"),
        "zero_extent": (_write(tmp / "flat.obj", "v 1 1 1\nv 1 1 1\nv 1 1 1\nf 1 2 3\n"), "zero extent"),
        "unsupported": (_write(tmp / "mesh.xyz", tri), "unsupported mesh format '.xyz'"),
    }


@pytest.mark.parametrize("case", ["missing", "directory", "garbage", "empty", "no_faces", "nan", "bad_index",
                                  "zero_extent", "unsupported"])
def test_bad_mesh_gives_one_line_and_nonzero_exit(tmp_path, case):
    path, needle = _bad_inputs(tmp_path)[case]
    out = tmp_path / "out"
    r = run_cli(["--mesh", str(path), "--preset", "smoke", "--out", str(out)], tmp_path / "cache", timeout=120)
    assert r.returncode != 0, r.stderr
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    assert lines[0].startswith("wir3d: error:")
    assert needle in lines[0]
    assert not (out / "curves.json").exists()
    cache = tmp_path / "cache"  # a rejected input leaves no folder (empty or not) in the cache
    assert not cache.exists() or not any(cache.iterdir()), list(cache.rglob("*"))


@pytest.mark.parametrize("args,needle", [
    (["--preset", "does-not-exist"], "unknown preset"),
    (["--encoder", "vgg"], "run.encoder"),
    (["--set", "stage1.lr=-1"], "stage1.lr"),
])
def test_bad_parameters(tmp_path, spot_path, args, needle):
    r = run_cli(["--mesh", str(spot_path), "--out", str(tmp_path / "o")] + args, tmp_path / "cache", timeout=120)
    assert r.returncode != 0
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr


def _read_curves(p: Path) -> np.ndarray:
    d = json.loads(p.read_text())
    return np.asarray([c["points"] for c in d["curves"]])


def _cache_folders(cache: Path) -> dict[str, int]:
    """Stage folder name -> mtime of its stage_info.json."""
    return {p.parent.name: p.stat().st_mtime_ns for p in cache.glob("*/*/stage_info.json")}


@pytest.mark.slow
def test_smoke_end_to_end(tmp_path, spot_path):
    out = tmp_path / "out"
    cache = tmp_path / "cache"
    r = run_cli(["--mesh", str(spot_path), "--preset", "smoke", "--out", str(out)], cache, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    for f in ("curves.json", "metrics.json", "turntable.gif", "config.toml"):
        assert (out / f).is_file(), f
    done = [l for l in r.stdout.splitlines() if l.startswith("wir3d: done:")]
    assert len(done) == 1 and str(out) in done[0] and " curves, coverage " in done[0], r.stdout
    assert "wir3d: render training views" in r.stdout  # renders say they are running
    doc = json.loads((out / "curves.json").read_text())
    assert doc["format"] == "wir3d-curves" and doc["version"] == 1 and doc["frame"] == "normalized"
    assert set(doc["normalization"]) == {"center", "scale"} and doc["normalization"]["scale"] > 0
    assert {c["stage"] for c in doc["curves"]} == {1, 2}
    pts = _read_curves(out / "curves.json")
    assert pts.shape[1:] == (4, 3) and np.isfinite(pts).all() and np.abs(pts).max() < 2.0
    m = json.loads((out / "metrics.json").read_text())
    assert m["preset"] == "smoke" and m["encoder"] == "lines" and m["n_curves"] == len(pts)
    assert abs(m["coverage_rms"] - m["coverage"] ** 0.5) < 1e-12 and 0 < m["coverage"] < 0.2
    assert m["line_chamfer_views"] == 24 and np.isfinite(m["line_chamfer"]) and m["line_chamfer"] > 0
    assert isinstance(m["warnings"], list)
    assert set(m["seconds"]) >= {"clean", "render_train", "stage1", "stage2", "eval"}
    sel = m["stage2"]["select"]  # the final choice from the pool (smoke turns it on)
    n_tex = m["n_texture_curves"]  # spot's texture strokes join the final choice's curves
    removed = m["stage2"]["strokes"]["removed"]  # the final strokes: idle geometric strokes leave, at most N in all
    assert sel["kept"] in {"optimised", *sel["greedy"]} and sum(sel["sources"].values()) == len(pts) - n_tex + len(removed)
    assert len(pts) <= 14 and 0.0 <= m["idle_strokes"] <= 1.0 and m["stroke_gain_min"] <= m["stroke_gain_median"]
    assert n_tex >= 1 and m["stage2"]["texture_strokes"]["texture_curves"] == list(range(len(pts) - n_tex, len(pts)))
    assert m["texture_recall"] is not None and "strokes" in m["seconds"]
    assert [c["texture"] for c in doc["curves"]] == [False] * (len(pts) - n_tex) + [True] * n_tex
    from PIL import Image

    gif = Image.open(out / "turntable.gif")
    assert gif.n_frames == 12
    # Every stage folder records what its key was made from.
    info = json.loads(next(cache.glob("*/render_train-*/stage_info.json")).read_text())
    assert info["params"]["render.hidden_lines"] is True and "views.res" in info["params"]
    assert set(info["inputs"]) == {"clean"}
    # Rerun into a new --out on the same cache: nothing recomputed, same curves.
    before = _cache_folders(cache)
    r2 = run_cli(["--mesh", str(spot_path), "--preset", "smoke", "--out", str(tmp_path / "out2")], cache, timeout=120)
    assert r2.returncode == 0, r2.stderr[-3000:]
    assert _cache_folders(cache) == before, "a cached rerun must not create or rewrite stage folders"
    assert np.array_equal(_read_curves(tmp_path / "out2" / "curves.json"), pts)
    # A stage-II knob: only new stage-II and eval folders.
    r3 = run_cli(["--mesh", str(spot_path), "--preset", "smoke", "--set", "stage2.lr=0.002",
                  "--out", str(tmp_path / "out3")], cache, timeout=120)
    assert r3.returncode == 0, r3.stderr[-3000:]
    after = _cache_folders(cache)
    new = {n.split("-")[0] for n in set(after) - set(before)}
    assert new == {"stage2", "select", "polish", "strokes", "eval"}, new  # the final choice and polish follow stage II
    assert all(after[n] == t for n, t in before.items()), "an upstream folder was rewritten"


def _files_mtimes(folder: Path) -> dict[str, float]:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()}


@pytest.mark.slow
def test_kill_during_stage1_then_resume_gives_identical_curves(tmp_path, spot_path):
    args = ["--mesh", str(spot_path), "--preset", "smoke",
            "--set", "stage1.iterations=600 stage1.checkpoint_every=25 stage2.iterations=20 eval.turntable_views=4 "
                     "eval.novel_views=false"]
    cache = tmp_path / "cache"
    env = dict(os.environ, WIR3D_CACHE=str(cache))
    proc = subprocess.Popen(LUIGI + args + ["--out", str(tmp_path / "a")], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 180
    ckpt = None
    while time.time() < deadline and proc.poll() is None:
        found = list(cache.glob("*/stage1-*.ckpt"))
        if found:
            ckpt = found[0]
            time.sleep(1.0)  # let it run past the first checkpoint
            break
        time.sleep(0.2)
    assert ckpt is not None, "stage I never wrote a checkpoint"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not list(cache.glob("*/stage1-*[0-9a-f]")), "a killed stage must not look complete"
    renders = next(cache.glob("*/render_train-*"))
    before = _files_mtimes(renders)
    r = run_cli(args + ["--out", str(tmp_path / "a")], cache)
    assert r.returncode == 0, r.stderr[-3000:]
    assert _files_mtimes(renders) == before, "renders were recomputed"
    stage = json.loads(next(cache.glob("*/stage1-*/stage.json")).read_text())
    assert stage["resumed_from"] > 0
    # the reference runs stage I and everything after it uninterrupted, from the same (copied) renders
    for folder in cache.glob("*/*"):
        if folder.is_dir() and folder.name.split("-")[0] in ("clean", "render_train", "evidence", "keypoints"):
            shutil.copytree(folder, tmp_path / "cache2" / folder.parent.name / folder.name)
    r = run_cli(args + ["--out", str(tmp_path / "b")], tmp_path / "cache2")
    assert r.returncode == 0, r.stderr[-3000:]
    a, b = _read_curves(tmp_path / "a" / "curves.json"), _read_curves(tmp_path / "b" / "curves.json")
    assert a.shape == b.shape
    assert np.allclose(a, b, atol=1e-6, rtol=0), np.abs(a - b).max()


def test_bad_keypoint_file_gives_one_line(tmp_path, spot_path):
    bad = _write(tmp_path / "kp.json", "[[0, 1]]")
    r = run_cli(["--mesh", str(spot_path), "--preset", "smoke", "--keypoints", str(bad), "--out", str(tmp_path / "o")],
                tmp_path / "cache", timeout=120)
    assert r.returncode != 0
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and "keypoint file" in lines[0], r.stderr
    assert not (tmp_path / "o" / "curves.json").exists()


def test_out_naming_a_file_is_one_line(tmp_path, spot_path):
    f = _write(tmp_path / "result.txt", "not a folder")
    r = run_cli(["--mesh", str(spot_path), "--preset", "smoke", "--out", str(f)], tmp_path / "cache", timeout=120)
    assert r.returncode != 0
    lines = [l for l in r.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and lines[0].startswith("wir3d: error:") and "names an existing file" in lines[0], r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    assert f.read_text() == "not a folder"


@pytest.mark.slow
def test_missing_mtl_is_one_warning_line_and_in_metrics(tmp_path):
    obj = _write(tmp_path / "tet.obj", "mtllib gone.mtl\nusemtl skin\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n"
                 "f 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    out = tmp_path / "out"
    r = run_cli(["--mesh", str(obj), "--preset", "smoke", "--out", str(out),
                 "--set", "stage1.iterations=10 stage2.iterations=10 eval.turntable_views=2"], tmp_path / "cache")
    assert r.returncode == 0, r.stderr[-3000:]
    warn = [l for l in r.stderr.splitlines() if "gone.mtl" in l]
    assert len(warn) == 1 and warn[0].startswith("wir3d: warning: "), r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert any("gone.mtl" in w for w in m["warnings"]), m["warnings"]


@pytest.mark.slow
def test_kill_during_renders_leaves_no_temporaries_after_rerun(tmp_path, spot_path):
    args = ["--mesh", str(spot_path), "--preset", "smoke", "--set",
            "stage1.iterations=10 stage2.iterations=10 eval.novel_views=false"]
    cache = tmp_path / "cache"
    env = dict(os.environ, WIR3D_CACHE=str(cache))
    proc = subprocess.Popen(LUIGI + args + ["--out", str(tmp_path / "a")], cwd=REPO, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 120
    tmp = []
    while time.time() < deadline and proc.poll() is None and not tmp:
        tmp = [p for p in cache.glob("*/.render_train-*.tmp-*") if (p / "cameras.json").exists() or p.is_dir()]
        time.sleep(0.1)
    assert tmp, "never saw a render in progress"
    time.sleep(0.5)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert list(cache.glob("*/.render_train-*.tmp-*")), "the kill should have left a temporary folder"
    r = run_cli(args + ["--out", str(tmp_path / "a")], cache)
    assert r.returncode == 0, r.stderr[-3000:]
    assert not list(cache.glob("*/.*.tmp-*")), list(cache.glob("*/.*.tmp-*"))
