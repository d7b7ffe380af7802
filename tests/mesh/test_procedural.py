"""The procedural demo mesh (pipeline/mesh/procedural.py) and the stand-ins of a bare clone (standins.py)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from PIL import Image
from scipy.spatial import cKDTree

from conftest import REPO, STAND_INS
from pipeline.errors import collect_warnings
from pipeline.mesh.clean import clean_mesh
from pipeline.mesh.load import mesh_content_hash
from pipeline.mesh.procedural import main, toy
from pipeline.mesh.standins import KINDS, write_kind
from test_mesh import expected_cleanup, raw_obj


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    assert main(["demo", str(out)]) == 0
    return out


def test_demo_files_load_textured_without_a_warning(demo, capsys):
    assert sorted(p.name for p in demo.iterdir()) == ["demo.mtl", "demo.obj", "demo.png"]
    capsys.readouterr()
    with collect_warnings() as seen:
        r = clean_mesh(demo / "demo.obj", remove_interior=False)
    assert r.meta["textured"] and r.meta["warnings"] == [] and seen.messages == []
    assert "wir3d: warning" not in capsys.readouterr().err
    assert r.texture.size == Image.open(demo / "demo.png").size == (1024, 1024)
    raw = raw_obj(demo / "demo.obj")
    assert raw["vt"] == len(raw["V"]) and r.meta["counts_after"]["faces"] == len(raw["F"])  # nothing repaired
    assert all(step.startswith("textured: skipped welding") for step in r.meta["repairs"]), r.meta["repairs"]
    # split at UV seams, closed once welded; one piece per part (body, head, snout, 4 legs, 2 ears, tail)
    welded = r.meta["counts_after_welded_by_position"]
    assert welded["boundary_edges"] == 0 and welded["non_manifold_edges"] == 0 and welded["components"] == 10
    assert r.meta["counts_after"]["vertices"] > welded["vertices"]


def test_demo_parts_lose_their_buried_ends(demo, capsys):
    """The toy's parts are pushed into each other (legs, head, ears into the body): the faces buried inside
    another part are the hidden interior, removed with one warning; every part keeps its visible faces."""
    capsys.readouterr()
    full = clean_mesh(demo / "demo.obj", remove_interior=False)
    with collect_warnings() as seen:
        r = clean_mesh(demo / "demo.obj")
    it = r.meta["interior"]
    assert len(seen.messages) == 1 and f"removed {it['faces_removed']} interior faces" in seen.messages[0]
    assert capsys.readouterr().err.count("wir3d: warning:") == 1
    assert 0 < it["faces_removed"] < 0.2 * len(full.faces) and 0.01 < it["area_fraction"] < 0.2
    assert len(r.faces) == len(full.faces) - it["faces_removed"]
    assert r.meta["counts_after"]["components"] == full.meta["counts_after"]["components"]  # no part vanishes
    assert r.uv.shape == (len(r.vertices), 2)


def test_demo_texture_has_regions_for_the_edges(demo):
    img = np.asarray(Image.open(demo / "demo.png").convert("RGB")).reshape(-1, 3).astype(np.int64)
    codes, counts = np.unique(img @ [65536, 256, 1], return_counts=True)
    colours = np.stack([codes // 65536, codes // 256 % 256, codes % 256], 1)
    big = colours[counts > 0.005 * len(img)]
    assert len(big) >= 6                                                  # orange, brown, cream, white, pink, black
    grey = big @ [0.299, 0.587, 0.114]
    assert grey.max() - grey.min() > 200                                  # strong edges for Canny


def test_demo_is_asymmetric_and_deterministic(demo, tmp_path):
    t = toy()
    v = t.vertices
    for axis in (0, 2):                                                   # no mirror symmetry
        m = v.copy()
        m[:, axis] = 2 * (0.5 * (v[:, axis].min() + v[:, axis].max())) - m[:, axis]
        assert cKDTree(v).query(m)[0].mean() > 0.01, axis
    assert main(["demo", str(tmp_path)]) == 0
    for name in ("demo.obj", "demo.mtl", "demo.png"):
        assert (tmp_path / name).read_bytes() == (demo / name).read_bytes(), name
    assert mesh_content_hash(tmp_path / "demo.obj") == mesh_content_hash(demo / "demo.obj")   # cache reused


@pytest.mark.parametrize("args,needle", [([], "expected 'demo OUT_DIR', got nothing"),
                                         (["demo"], "expected 'demo OUT_DIR', got demo"),
                                         (["cow", "out"], "unknown procedural mesh 'cow'"),
                                         (["demo", "a", "b"], "expected 'demo OUT_DIR'"),
                                         (["demo", "FILE"], "names an existing file, not a folder")])
def test_cli_bad_arguments_are_one_error_line(tmp_path, capsys, args, needle):
    (tmp_path / "FILE").write_text("x")
    args = [str(tmp_path / a) if a == "FILE" else a for a in args]
    assert main(args) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wir3d: error: ") and needle in lines[0], err
    assert out == ""


def test_cli_runs_as_a_module(tmp_path):
    r = subprocess.run([sys.executable, "-m", "pipeline.mesh.procedural", "demo", str(tmp_path / "d")], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "d" / "demo.obj").is_file() and str(tmp_path / "d" / "demo.obj") in r.stdout
    r = subprocess.run([sys.executable, "-m", "pipeline.mesh.procedural"], cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and r.stderr.startswith("wir3d: error: ")


# --- the stand-ins keep the property each one is for (also where the shared meshes are present) ------

def _has(path, kind):
    raw, exp = raw_obj(path), expected_cleanup(path)
    sides = {p.suffix for p in path.parent.iterdir()}
    polygon_sizes = {len(line.split()) - 1 for line in path.read_text().splitlines() if line.startswith("f ")}
    centre = 0.5 * (raw["V"].min(0) + raw["V"].max(0))
    return {
        "toy": sides == {".obj", ".mtl", ".png"} and raw["vt"] > 0 and exp["duplicates"] > 0,
        "toy-untextured": sides == {".obj"} and raw["vt"] == 0 and exp["non_manifold_edges"] == 0,
        "toy-uv-seams": sides == {".obj"} and raw["vt"] > 0 and not raw["mtllibs"] and exp["duplicates"] > 0,
        "missing-mtl": raw["mtllibs"] == ["vase.mtl"] and ".mtl" not in sides and 4 in polygon_sizes,
        "double-sided-parts": len(raw["groups"]) >= 6 and exp["duplicate_faces"] == exp["faces_in"] // 2
        and exp["non_manifold_edges"] > 0,
        "messy-cad": exp["close"] > 0 and exp["non_manifold_edges"] > 0 and ".mtl" not in sides,
        "holes-unreferenced": exp["unreferenced"] > 0,
        "patches": exp["duplicates"] > 0 and len(raw["groups"]) >= 4,
        "off-centre-quads": polygon_sizes == {3, 4} and np.linalg.norm(centre) > 2,
        "dense": exp["faces_in"] > 20000 and exp["non_manifold_edges"] == 0,
    }[kind]


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_stand_in_has_its_property(tmp_path, kind):
    path = write_kind(kind, tmp_path)
    assert _has(path, kind)
    r = clean_mesh(path)
    assert r.meta["textured"] == (kind == "toy")
    a = r.meta["counts_after"]
    assert a["faces"] > 0 and a["non_manifold_edges"] == 0
    if kind in ("missing-mtl", "messy-cad"):
        assert any("not found" in w for w in r.meta["warnings"])
    if kind in ("holes-unreferenced", "missing-mtl", "messy-cad", "patches", "off-centre-quads"):
        assert a["boundary_edges"] > 0                                 # open, as the mesh it stands for


def test_every_stand_in_is_a_known_kind():
    assert set(STAND_INS.values()) <= set(KINDS)
    with pytest.raises(Exception, match="unknown procedural mesh"):
        write_kind("nope", "/tmp")
