"""The Blender add-on ``wir3d_blender/``: its package (manifest, ``make blender-addon``, Blender's own
validator), its plain-Python parts against the project's, and, headless in the project's bpy, installed
from the zip as Blender installs an extension from disk, "Import result" on a real smoke result and
"Abstract" against a stand-in ``wir3d`` command."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import REPO, shared_mesh
from pipeline.export.context import STAGE_COLORS, TEXTURE_COLOR
from pipeline.export.curves_json import STAGE_REFINE, curves_document, write_curves_json
from pipeline.geometry.frame import UP_AXES, Frame

sys.path.insert(0, str(REPO))
from wir3d_blender.job import Job, command, find_executable  # noqa: E402  (plain Python, no bpy)
from wir3d_blender.result import KINDS, ResultError, read_result, stroke_kind, to_original  # noqa: E402

ADDON = REPO / "wir3d_blender"
WORKER = Path(__file__).with_name("addon_worker.py")
_BOOTSTRAP = "import bpy, runpy, sys; sys.argv = sys.argv[1:]; runpy.run_path(sys.argv[0], run_name='__main__')"


def _blender_ext() -> Path:
    """Blender's extension tool in the bpy wheel, found without importing bpy here (bpy before pymeshlab)."""
    import importlib.util

    origin = Path(importlib.util.find_spec("bpy").origin).parent
    found = sorted(origin.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    assert found, "Blender's extension tool is not in the bpy wheel"
    return found[0]


@pytest.fixture(scope="module")
def addon_zip(tmp_path_factory) -> Path:
    """The zip that ``make blender-addon`` builds (into a temporary ``ADDON_DIST``)."""
    dist = tmp_path_factory.mktemp("dist")
    r = subprocess.run(["make", "-s", "blender-addon", f"ADDON_DIST={dist}"], cwd=REPO, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    manifest = tomllib.loads((ADDON / "blender_manifest.toml").read_text())
    zips = sorted(dist.glob("*.zip"))
    assert [z.name for z in zips] == [f"wir3d_blender-{manifest['version']}.zip"]
    return zips[0]


def test_manifest_has_the_extension_keys():
    m = tomllib.loads((ADDON / "blender_manifest.toml").read_text())
    for key in ("schema_version", "id", "version", "name", "tagline", "maintainer", "type", "blender_version_min",
                "license"):
        assert isinstance(m.get(key), (str, list)) and m[key], key
    assert m["id"] == "wir3d_blender" and m["type"] == "add-on"
    assert tuple(int(x) for x in m["blender_version_min"].split(".")) >= (4, 2, 0)
    assert m["license"] and all(x.startswith("SPDX:") for x in m["license"])
    assert len(m["tagline"]) <= 64 and not m["tagline"].endswith((".", "!"))
    text = (ADDON / "__init__.py").read_text()
    assert "def register()" in text and "def unregister()" in text


def test_blender_validates_the_folder_and_the_zip(addon_zip):
    tool = _blender_ext()
    for target in (ADDON, addon_zip):
        r = subprocess.run([sys.executable, str(tool), "validate", str(target)], capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 0 and "Success" in r.stdout, r.stdout + r.stderr
    import zipfile

    names = set(zipfile.ZipFile(addon_zip).namelist())
    assert {"blender_manifest.toml", "__init__.py", "ops.py", "panel.py", "scene.py", "result.py", "job.py"} <= names
    assert not any("__pycache__" in n for n in names)


def test_the_addon_imports_nothing_of_the_project():
    import ast

    for f in ADDON.glob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
            assert not any(n.split(".")[0] in ("pipeline", "tasks", "wir3d", "torch", "numpy") for n in names), (f, names)


@pytest.mark.parametrize("up", UP_AXES)
def test_to_original_is_the_frame_of_the_pipeline(up):
    g = np.random.default_rng(len(up))
    frame = Frame.for_up(g.normal(size=3), 2.5, up)
    pts = g.normal(size=(7, 3))
    assert np.allclose(to_original(pts.tolist(), frame.as_dict()), frame.to_original(pts), atol=1e-12)


def test_stroke_kinds_and_their_colours_are_the_viewers():
    assert list(KINDS) == ["stage-1", "stage-2", "texture", "refine"]
    assert [c for _, c in KINDS.values()] == [STAGE_COLORS[1], STAGE_COLORS[2], TEXTURE_COLOR, STAGE_COLORS[STAGE_REFINE]]
    assert [stroke_kind(c) for c in ({"stage": 1}, {"stage": 2}, {"stage": 2, "texture": True}, {"stage": "refine"},
                                     {"stage": 2, "texture": False})] == ["stage-1", "stage-2", "texture", "refine",
                                                                          "stage-2"]
    with pytest.raises(ResultError, match="unknown curve stage"):
        stroke_kind({"stage": 7})


def test_read_result_errors(tmp_path):
    with pytest.raises(ResultError, match="no curves.json"):
        read_result(tmp_path)
    (tmp_path / "curves.json").write_text('{"format": "other"}')
    with pytest.raises(ResultError, match="not a wir3d-curves file"):
        read_result(tmp_path)


def _fake_wir3d(folder: Path, curves_json: Path | None, fail: bool = False) -> Path:
    """A stand-in ``wir3d`` command: records its arguments and the mesh it got in ``--out``, prints progress
    lines and writes ``curves_json`` there (or fails with a ``wir3d: error:`` line)."""
    exe = folder / ("wir3d-fail" if fail else "wir3d")
    exe.write_text(textwrap.dedent(f"""\
        #!{sys.executable}
        import json, shutil, sys, time
        from pathlib import Path
        args = sys.argv[1:]
        out = Path(args[args.index("--out") + 1])
        out.mkdir(parents=True, exist_ok=True)
        (out / "args.json").write_text(json.dumps(args))
        shutil.copy(args[1], out / "received.obj")
        if {fail!r}:
            print("wir3d: error: mesh file has no faces: " + args[1], file=sys.stderr)
            sys.exit(2)
        for step in ("clean mesh", "stage I", "stage II"):
            print(f"wir3d: {{step}} (mesh.obj)", flush=True)
            time.sleep(0.05)
        shutil.copy({str(curves_json)!r}, out / "curves.json")
        print("wir3d: done: " + str(out), flush=True)
        """))
    exe.chmod(0o755)
    return exe


def test_job_reads_progress_and_the_error_line(tmp_path):
    doc = tmp_path / "c.json"
    doc.write_text("{}")
    mesh = tmp_path / "m.obj"
    mesh.write_text("v 0 0 0\n")
    assert command("wir3d", mesh, "smoke", 12, "-z", tmp_path / "o") == [
        "wir3d", "abstract", str(mesh), "--preset", "smoke", "--curves", "12", "--up=-z", "--out", str(tmp_path / "o")]
    with pytest.raises(ValueError):
        command("wir3d", mesh, "smoke", 12, "up", tmp_path)
    ok = _fake_wir3d(tmp_path, doc)
    assert find_executable(str(ok)) == str(ok) and find_executable(str(tmp_path / "missing")) is None
    for exe, rc, latest in ((ok, 0, "wir3d: done: "), (_fake_wir3d(tmp_path, doc, fail=True), 2, "wir3d: error:")):
        job = Job(command(str(exe), mesh, "smoke", 12, "y", tmp_path / f"out-{exe.name}"))
        t0 = time.time()
        while job.poll() is None and time.time() - t0 < 30:
            time.sleep(0.01)
        assert job.returncode == rc and job.latest.startswith(latest)
        if rc == 0:
            assert job.error is None and "wir3d: stage I (mesh.obj)" in job.tail
        else:
            assert job.failure() == f"wir3d: error: mesh file has no faces: {mesh}"


def _run_worker(job: dict, tmp: Path, timeout: float = 300, **env_extra: str) -> dict:
    job_path = tmp / "job.json"
    job_path.write_text(json.dumps(job))
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp / "blender-user"), PYTHONUNBUFFERED="1", **env_extra)
    r = subprocess.run([sys.executable, "-c", _BOOTSTRAP, str(WORKER), str(job_path)], capture_output=True, text=True,
                       timeout=timeout, env=env, cwd=tmp, stdin=subprocess.DEVNULL)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("WIR3D_TEST ")]
    assert r.returncode == 0 and lines, (r.stdout + r.stderr)[-4000:]
    return json.loads(lines[-1][len("WIR3D_TEST "):])


def _expected(folder: Path) -> tuple[np.ndarray, list[str], dict]:
    """(N, 4, 3) control points of ``curves.json`` in the file's coordinates (the pipeline's Frame), kinds."""
    doc = json.loads((folder / "curves.json").read_text())
    frame = Frame.from_dict(doc["normalization"])
    pts = frame.to_original(np.asarray([c["points"] for c in doc["curves"]], dtype=np.float64))
    return pts, [stroke_kind(c) for c in doc["curves"]], doc


def _check_imported(out: dict, folder: Path, tol: float) -> None:
    """One curve object per curve: one 2-point cubic Bézier whose handles are the inner control points, in the
    object's local coordinates, parented to it, in its kind's collection; its ends on the mesh surface."""
    pts, kinds, doc = _expected(folder)
    assert out["import_ret"] == ["FINISHED"]
    objs = out["imported"]
    assert len(objs) == len(pts)
    by_curve = {o["curve"]: o for o in objs}
    assert sorted(by_curve) == list(range(len(pts)))
    eye = np.eye(4).tolist()
    scale = doc["normalization"]["scale"]
    world = np.asarray(out["object"]["world"])
    for i, (p, kind) in enumerate(zip(pts, kinds)):
        o = by_curve[i]
        assert (o["type"], o["splines"], o["spline_type"], o["n_points"]) == ("CURVE", 1, "BEZIER", 2)
        assert np.allclose(o["points"], p, atol=1e-5 * scale), i
        assert o["handle_types"] == ["FREE", "FREE"]
        assert o["parent"] == out["object"]["name"]
        assert np.allclose(o["parent_inverse"], eye) and np.allclose(o["basis"], eye)
        assert np.allclose(o["world"], world, atol=1e-6)   # local = the object's: the curves ride on it
        assert o["kind"] == kind and o["collection_kind"] == [kind]
        assert o["collections"] == [f"{folder.name}: {KINDS[kind][0]}"]
        assert o["stage"] == str(doc["curves"][i]["stage"])
        assert o["material"] == f"WIR3D {KINDS[kind][0]}"
    ends = np.asarray([d for o in objs for d in o["end_distance"]])
    assert np.median(ends) < tol * scale, np.median(ends)
    cols = out["collections"]
    root = cols[f"WIR3D {folder.name}"]
    assert sorted(root["children"]) == sorted(f"{folder.name}: {KINDS[k][0]}" for k in set(kinds))
    for k in set(kinds):
        c = cols[f"{folder.name}: {KINDS[k][0]}"]
        assert c["kind"] == k and c["objects"] == kinds.count(k)


def _registered_ok(out: dict) -> None:
    assert out["install"] == ["FINISHED"]
    reg = out["registered"]
    assert reg["ops"] == ["abstract", "import_result"]
    assert reg["classes"] == ["WIR3D_OT_abstract", "WIR3D_OT_import_result", "WIR3D_PG_settings", "WIR3D_PT_main"]
    assert reg["panel"] == {"bl_space_type": "VIEW_3D", "bl_region_type": "UI", "bl_category": "WIR3D"}
    assert {"preset", "curves", "up", "executable", "out_dir"} <= set(reg["props"])
    assert reg["curves"] == [40, 4, 160] and reg["preset"] == "cpu" and reg["executable"] == "wir3d"
    assert reg["up"] == ["AUTO", ["AUTO", "X", "Y", "Z", "NEG_X", "NEG_Y", "NEG_Z"]]


def _z_up_result(folder: Path) -> Path:
    """A result folder of a z-up file (``normalization.rotation``): 4 curves of every kind on a unit cube's
    faces (the cube of Blender's ``primitive_cube_add(size=1)``)."""
    frame = Frame.for_up([0.1, 0.2, -0.1], 0.9, "z")
    orig = []
    for k in range(6):  # segments across the cube's faces x = +-0.5, y = +-0.5
        axis, sign = k % 2, (1 if k < 3 else -1)
        p0 = np.array([0.3 * sign, -0.3, 0.15 * (k - 2.5)])
        p0[axis] = 0.5 * sign
        p3 = p0.copy()
        p3[1 - axis] *= -1
        p3[1 - axis] += 0.1
        orig.append(np.stack([p0 + (p3 - p0) * t for t in (0, 1 / 3, 2 / 3, 1)]))
    norm = frame.to_normalized(np.asarray(orig))
    stages = [(1, torch.tensor(norm[:2])), (2, torch.tensor(norm[2:5])), (STAGE_REFINE, torch.tensor(norm[5:]))]
    doc = curves_document(stages, frame, curve_extra=[{}, {}, {}, {"texture": True}, {"texture": True}, {}])
    folder.mkdir(parents=True)
    write_curves_json(folder / "curves.json", doc)
    return folder


def test_import_result_and_abstract_headless(tmp_path, addon_zip):
    """Fast: a cube moved, turned and scaled; a z-up result of every stroke kind imported onto it; "Abstract"
    with a stand-in command (the modal timer needs a window; executed, the operator waits for the command)."""
    result = _z_up_result(tmp_path / "cube-result")
    job = {"zip": str(addon_zip), "mesh": None, "import": str(result),
           "transform": {"location": [1.0, -2.0, 0.5], "rotation": [0.3, 0.0, 1.1], "scale": [2.0, 2.0, 2.0]},
           "abstract": [{"executable": str(_fake_wir3d(tmp_path, result / "curves.json")), "out": str(tmp_path / "o1"),
                         "curves": 12, "preset": "smoke"},
                        {"executable": str(_fake_wir3d(tmp_path, result / "curves.json", fail=True)),
                         "out": str(tmp_path / "o2")},
                        {"executable": str(tmp_path / "no-such-wir3d"), "out": str(tmp_path / "o3")}]}
    out = _run_worker(job, tmp_path)
    _registered_ok(out)
    _check_imported(out, result, tol=1e-5)
    ok, failed, missing = out["abstract"]
    assert ok["ret"] == ["FINISHED"] and not ok["running"] and ok["status"].startswith("wir3d: done: 6 strokes")
    assert len(ok["curves"]) == 6 and all(c["parent"] == out["object"]["name"] for c in ok["curves"])
    args = json.loads((tmp_path / "o1" / "args.json").read_text())
    assert args[0] == "abstract" and args[1].endswith(".obj")
    assert args[2:] == ["--preset", "smoke", "--curves", "12", "--up=z", "--out", str(tmp_path / "o1")]
    # the exported mesh is the object's local coordinates (its transform not applied), axes as in Blender
    v = np.asarray([[float(x) for x in ln.split()[1:4]] for ln in (tmp_path / "o1" / "received.obj").read_text().splitlines()
                    if ln.startswith("v ")])
    local = np.asarray(out["object"]["vertices"])
    assert len(v) == len(local) and np.allclose(np.sort(v, axis=0), np.sort(local, axis=0), atol=1e-6)
    assert failed["ret"] is None and "wir3d: error: mesh file has no faces" in failed["error"]
    assert failed["status"].startswith("wir3d: error:") and not failed["running"] and not failed["curves"]
    assert missing["ret"] is None and "is not on PATH" in missing["error"]


@pytest.mark.slow
def test_import_a_smoke_result_onto_the_mesh_it_came_from(tmp_path_factory, addon_zip):
    """Acceptance: spot's smoke result imported onto spot.obj as Blender imports it (default axes: y-up file,
    the object turned 90 degrees, its vertices in the file's coordinates) and then moved: the curves match
    curves.json in the object's coordinates and their ends lie on its surface."""
    from result_helpers import shared_cache, smoke_result

    root = tmp_path_factory.mktemp("addon")
    result = smoke_result(root, cache=shared_cache(tmp_path_factory))
    mesh = json.loads((result / ".wir3d-run.json").read_text())["mesh"]
    assert Path(mesh).resolve() == shared_mesh("spot").resolve()
    job = {"zip": str(addon_zip), "mesh": mesh, "import": str(result),
           "transform": {"location": [0.5, 1.0, 0.0], "rotation": [1.5707963, 0.0, 0.7], "scale": [1.5, 1.5, 1.5]}}
    out = _run_worker(job, root)
    _registered_ok(out)
    _check_imported(out, result, tol=0.03)
    assert np.allclose(out["object"]["rotation"][0], np.pi / 2, atol=1e-5)  # the importer turned the object


WIR3D = Path(sys.executable).with_name("wir3d")  # the project's console command (pip install -e .)


@pytest.mark.slow
@pytest.mark.skipif(not WIR3D.is_file(), reason="the wir3d command is not installed in this environment")
def test_abstract_with_the_wir3d_command(tmp_path, addon_zip):
    """"Abstract" end to end with the real command: spot as Blender imports it, turned, moved and scaled; the
    export is in its local coordinates (the file's own, y up: "Auto" finds y), so the result's normalisation is
    that of spot.obj itself and the strokes come back onto its surface, parented to it."""
    out_dir = tmp_path / "out"
    job = {"zip": str(addon_zip), "mesh": str(shared_mesh("spot")), "import": None,
           "transform": {"location": [0.5, 1.0, 0.0], "rotation": [1.5707963, 0.0, 0.7], "scale": [1.5, 1.5, 1.5]},
           "abstract": [{"executable": str(WIR3D), "out": str(out_dir), "curves": 12, "preset": "smoke"}]}
    out = _run_worker(job, tmp_path, timeout=600, WIR3D_CACHE=str(tmp_path / "cache"))
    (run,) = out["abstract"]
    assert run["ret"] == ["FINISHED"] and run["error"] is None and not run["running"], run
    pts, kinds, doc = _expected(out_dir)
    assert run["status"] == f"wir3d: done: {len(pts)} strokes from {out_dir}"
    assert len(run["curves"]) == len(pts) and all(c["parent"] == out["object"]["name"] for c in run["curves"])
    got = np.asarray([c["points"] for c in sorted(run["curves"], key=lambda c: c["curve"])])
    assert np.allclose(got, pts, atol=1e-5)
    assert np.median([d for c in run["curves"] for d in c["end_distance"]]) < 0.03 * doc["normalization"]["scale"]
    assert "rotation" not in doc["normalization"], "Auto up is the file's y: no rotation"
    assert json.loads((out_dir / "metrics.json").read_text())["n_curves"] == len(pts)
