"""``svg/<view>.svg`` for illustrators: one group per stroke kind in the viewer's colours, visible and hidden
parts apart, cubic segments within a fraction of a pixel; read with a real XML parser, drawn by Chromium and
Inkscape (when installed), and checked against ``curves.json`` on a real textured result."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from export_helpers import chromium, clean_folder  # noqa: F401  (a fixture)
from pipeline.config.schema import Config
from pipeline.errors import collect_warnings
from pipeline.evaluate.lines import hidden_samples
from pipeline.export import ExportContext
from pipeline.export.context import STAGE_COLORS, TEXTURE_COLOR
from pipeline.export.curves_json import STAGE_REFINE
from pipeline.export.svg import HIDDEN_STYLE, SVG_HIDDEN_MARGIN, svg_document, write_svgs
from pipeline.export.svg_paths import FIT_TOL_PX, bezier_points, fit_segments, hausdorff_px
from pipeline.geometry.curves import sub_curves
from pipeline.geometry.cameras import Camera, novel_views, project
from pipeline.geometry.distance import raycasting_scene
from pipeline.geometry.frame import Frame
from pipeline.raster import stroke_width_px

SVG_NS, INK_NS = "http://www.w3.org/2000/svg", "http://www.inkscape.org/namespaces/inkscape"
KINDS = ["stage-1", "stage-2", "texture", "refine"]
COLORS = {"stage-1": STAGE_COLORS[1], "stage-2": STAGE_COLORS[2], "texture": TEXTURE_COLOR,
          "refine": STAGE_COLORS[STAGE_REFINE]}
FRAME = Frame([0.5, -1.0, 2.0], 2.0)
K = 0.5522847498  # quarter circle as a cubic


def _rings() -> torch.Tensor:
    """8 quarter-circle cubics: a ring of radius 0.86 around the radius-0.8 sphere in the plane y = 0.1, and a
    tilted one; from every novel view each ring has a visible front and a hidden back."""
    out = []
    for tilt in (0.0, 0.6):
        c, s = np.cos(tilt), np.sin(tilt)
        rot = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        for q in range(4):
            a0, a1 = q * np.pi / 2, (q + 1) * np.pi / 2
            p0, p3 = np.array([np.cos(a0), 0, np.sin(a0)]), np.array([np.cos(a1), 0, np.sin(a1)])
            t0, t1 = np.array([-np.sin(a0), 0, np.cos(a0)]), np.array([-np.sin(a1), 0, np.cos(a1)])
            pts = 0.86 * np.stack([p0, p0 + K * t0, p3 - K * t1, p3]) @ rot.T + [0, 0.1 * (tilt == 0), 0]
            out.append(pts)
    return torch.tensor(np.asarray(out), dtype=torch.float64)


#: the rings' stages and texture flags, not sorted by stage, so curves.json's order differs from theirs
STAGES = [1, 2, 2, STAGE_REFINE, 2, 1, 2, STAGE_REFINE]
TEXTURE = [False, False, True, False, True, False, False, False]


def _kind(stage, texture: bool) -> str:
    return "texture" if texture else {"1": "stage-1", "2": "stage-2", "refine": "refine"}[str(stage)]


def _file_index() -> list[int]:
    """Each ring's index in curves.json (grouped by stage, stable)."""
    order = sorted(range(len(STAGES)), key=lambda i: STAGES[i])
    index = [0] * len(STAGES)
    for k, i in enumerate(order):
        index[i] = k
    return index


def _paths(root: ET.Element) -> list[dict]:
    """Every path with its layer (hidden / visible) and group, as the document nests them."""
    out = []
    for layer in root.findall(f"{{{SVG_NS}}}g"):
        for group in layer.findall(f"{{{SVG_NS}}}g"):
            for p in group.findall(f"{{{SVG_NS}}}path"):
                a, b = map(float, p.get("data-t").split())
                out.append({"layer": layer.get("id"), "group": group.get("id"), "curve": int(p.get("data-curve")),
                            "stage": p.get("data-stage"), "kind": p.get("data-kind"), "class": p.get("class"),
                            "hidden": p.get("data-hidden") == "true", "t": (a, b), "d": p.get("d")})
    return out


def _drawn(d: str) -> tuple[np.ndarray, int, int]:
    """(points of the drawn path, sampled; number of cubic segments; number of polyline points)."""
    tokens = re.findall(r"[MCL]|-?\d+\.?\d*(?:e-?\d+)?,-?\d+\.?\d*(?:e-?\d+)?", d)
    pts: list[np.ndarray] = []
    cubics = lines = 0
    cmd, buf = None, []
    for tok in tokens + ["M"]:
        if tok in "MCL":
            if cmd == "C":
                for k in range(0, len(buf), 3):
                    ctrl = np.stack([pts[-1], *buf[k:k + 3]])
                    pts.extend(bezier_points(ctrl, np.linspace(0, 1, 65))[1:])
                    cubics += 1
            elif cmd in ("M", "L"):
                pts.extend(buf)
                lines += len(buf) if cmd == "L" else 0
            cmd, buf = tok, []
        else:
            buf.append(np.array([float(x) for x in tok.split(",")]))
    return np.asarray(pts), cubics, lines


def _check_document(root: ET.Element, width: float) -> None:
    """Two layers (hidden first, beneath), each with the four kinds in order, in the viewer's colours."""
    layers = root.findall(f"{{{SVG_NS}}}g")
    assert [g.get("id") for g in layers] == ["hidden", "visible"]
    assert all(g.get(f"{{{INK_NS}}}groupmode") == "layer" for g in layers)
    hidden, visible = layers
    for layer, prefix in ((hidden, "hidden-"), (visible, "")):
        groups = layer.findall(f"{{{SVG_NS}}}g")
        assert [g.get("id") for g in groups] == [prefix + k for k in KINDS]
        assert [g.get("stroke") for g in groups] == [COLORS[k] for k in KINDS]
    assert float(visible.get("stroke-width")) == pytest.approx(width, rel=1e-3)
    assert float(hidden.get("stroke-width")) == pytest.approx(HIDDEN_STYLE["width"] * width, rel=1e-3)
    assert float(hidden.get("stroke-opacity")) < 1 and hidden.get("stroke-dasharray")
    assert visible.get("stroke-opacity") is None and visible.get("stroke-dasharray") is None


def _example(tmp_path: Path, clean: Path, res: int = 256) -> tuple[Path, torch.Tensor, Config]:
    cfg = Config()
    cfg.eval.res = res
    ctx = ExportContext(cfg=cfg, folders={"clean": clean}, curve_extra=[{"texture": t} for t in TEXTURE])
    curves = _rings().float()
    return write_svgs(curves, STAGES, FRAME, tmp_path, ctx), curves, cfg


def test_svg_groups_hidden_parts_and_cubic_segments(tmp_path, clean_folder):
    folder, curves, cfg = _example(tmp_path, clean_folder)
    with np.load(clean_folder / "mesh.npz") as d:
        scene = raycasting_scene(d["vertices"], d["faces"])
    cams = novel_views(cfg.views.radius, cfg.views.fov_deg, 256)
    files = sorted(folder.glob("*.svg"))
    assert len(files) == len(cams) == 24
    index, P = _file_index(), curves.double().numpy()
    curve_of = {index[i]: i for i in range(len(P))}
    n_cubic = n_line = 0
    hidden_seen = set()
    for f, cam in zip(files, cams):
        root = ET.parse(f).getroot()
        _check_document(root, stroke_width_px(256, cfg.render.line_width_at_512))
        by_curve: dict[int, list[dict]] = {}
        for p in _paths(root):
            i = curve_of[p["curve"]]
            kind = _kind(STAGES[i] if STAGES[i] != STAGE_REFINE else "refine", TEXTURE[i])
            assert p["group"] == ("hidden-" if p["hidden"] else "") + kind and p["kind"] == kind
            assert p["layer"] == ("hidden" if p["hidden"] else "visible")
            assert p["stage"] == ("refine" if STAGES[i] == STAGE_REFINE else str(STAGES[i]))
            assert ("texture" in p["class"].split()) == TEXTURE[i]
            by_curve.setdefault(i, []).append(p)
            a, b = p["t"]
            # the run is what the metrics' hidden-sample test says, inside (away from its ends)
            ts = np.linspace(a, b, 12)[1:-1]
            if b - a > 0.02:
                hid = hidden_samples(bezier_points(P[i], ts), cam.eye, scene, SVG_HIDDEN_MARGIN)
                assert (hid == p["hidden"]).all(), (f.name, i, p["t"])
            # the drawn path is the projected curve on [a, b] within the fit tolerance (+ 0.01 px rounding)
            drawn, c, ln = _drawn(p["d"])
            n_cubic, n_line = n_cubic + c, n_line + ln
            truth = project(torch.from_numpy(bezier_points(P[i], np.linspace(a, b, 600))), [cam])[0][0].numpy()
            assert hausdorff_px(drawn, truth) < FIT_TOL_PX + 0.05, (f.name, i)
        assert sorted(by_curve) == list(range(len(P))), f.name
        for i, runs in by_curve.items():  # runs cover [0, 1], in order, alternating
            runs.sort(key=lambda p: p["t"][0])
            assert runs[0]["t"][0] == 0 and runs[-1]["t"][1] == 1
            assert all(abs(r["t"][1] - s["t"][0]) < 1e-5 and r["hidden"] != s["hidden"] for r, s in zip(runs, runs[1:]))
            hidden_seen |= {(i, r["hidden"]) for r in runs}
    assert {h for _, h in hidden_seen} == {True, False}
    assert n_cubic > 0 and n_line == 0  # circle arcs seen from 2.2 away: cubics everywhere


def test_subcurve_and_the_cubic_fit():
    g = np.random.default_rng(3)
    P = g.normal(size=(4, 3)) * 0.5
    Q = sub_curves(torch.from_numpy(P)[None], 0.2, 0.7)[0].numpy()
    s = np.linspace(0, 1, 9)
    assert np.allclose(bezier_points(Q, s), bezier_points(P, 0.2 + 0.5 * s))
    cam = Camera(10.0, 30.0, 2.2, 60.0, 512)
    segs = fit_segments(P, 0.0, 1.0, cam)
    assert segs and all(k == "C" for k, _ in segs)
    # a straight segment running from the eye's side into the distance: one cubic holds it (the ends and end
    # tangents of a projection are those of the projected control points)
    eye = cam.eye
    line = np.stack([eye * (0.9 - 0.5 * k) for k in (0, 1 / 3, 2 / 3, 1)]) + [0.05, 0.02, 0.0]
    assert [k for k, _ in fit_segments(line, 0, 1, cam)] == ["C"]
    # a curve passing close to the camera plane: strongly rational, split; beyond MAX_DEPTH it is a polyline
    near = np.stack([eye * 0.5 + [0.6, 0, 0], eye * 1.4, eye * 1.4 + [0.3, 0.3, 0], eye * 0.5 - [0.6, 0, 0]])
    kinds = [k for k, _ in fit_segments(near, 0, 1, cam, depth=1)]
    assert "L" in kinds and len(fit_segments(near, 0, 1, cam)) > len(kinds)


def test_svg_without_the_mesh_draws_every_part_visible(tmp_path):
    cfg = Config()
    cfg.eval.res = 256
    c = 0.3 * torch.randn(3, 4, 3, generator=torch.Generator().manual_seed(2))
    with collect_warnings() as log:
        folder = write_svgs(c, [1, 2, STAGE_REFINE], FRAME, tmp_path, ExportContext(cfg=cfg))
    assert any("svg: the cleaned mesh is not in the cache" in m for m in log.messages)
    cams = novel_views(cfg.views.radius, cfg.views.fov_deg, 256)
    root = ET.parse(sorted(folder.glob("*.svg"))[0]).getroot()
    assert root.tag == f"{{{SVG_NS}}}svg" and root.get("viewBox") == "0 0 256 256"
    paths = _paths(root)
    assert [p["stage"] for p in paths] == ["1", "2", "refine"] and not any(p["hidden"] for p in paths)
    assert [p["class"] for p in paths] == ["stage-1 visible", "stage-2 visible", "stage-refine visible"]
    uv, _ = project(c[:, 0].double(), [cams[0]])
    for p, q in zip(paths, uv[0].numpy()):  # each path starts at P0 seen by the view (row 0 at the top)
        x, y = map(float, p["d"].split()[1].split(","))
        assert abs(x - q[0]) < 1e-2 and abs(y - q[1]) < 1e-2


def _one_view(tmp_path: Path, clean: Path, res: int = 512) -> tuple[Path, str, Camera, torch.Tensor]:
    """One view's SVG of the rings on the sphere at ``res``, written as ``view.svg``."""
    with np.load(clean / "mesh.npz") as d:
        scene = raycasting_scene(d["vertices"], d["faces"])
    cam = Camera(20.0, 45.0, 2.2, 60.0, res)
    groups = [("texture" if t else str(s)) for s, t in zip(STAGES, TEXTURE)]
    text = svg_document(_rings(), STAGES, cam, stroke_width_px(res, 3.0), groups=groups, scene=scene,
                        index=_file_index())
    path = tmp_path / "view.svg"
    path.write_text(text)
    return path, text, cam, _rings()


def _check_picture(png: Path, text: str) -> None:
    """Each visible path's middle is drawn in its kind's colour; hidden paths are drawn lighter."""
    img = np.asarray(Image.open(png).convert("RGB"), dtype=np.float64)
    assert img.shape[:2] == (512, 512)
    white = np.array([255.0, 255, 255])
    dark = {True: [], False: []}
    for p in _paths(ET.fromstring(text)):
        pts, _, _ = _drawn(p["d"])
        x, y = pts[len(pts) // 2]
        patch = img[int(y) - 1:int(y) + 2, int(x) - 1:int(x) + 2].reshape(-1, 3)
        px = patch[np.argmin(patch.sum(1))]  # the darkest pixel at the stroke's middle
        rgb = np.array([int(COLORS[p["kind"]][k:k + 2], 16) for k in (1, 3, 5)], dtype=np.float64)
        dark[p["hidden"]].append(255 - px.mean())
        if not p["hidden"]:
            assert np.linalg.norm(px - rgb) < 60 < np.linalg.norm(px - white), (p["group"], px, rgb)
    assert dark[True] and dark[False] and np.mean(dark[True]) < 0.6 * np.mean(dark[False])
    assert (img.min(axis=2) > 250).mean() > 0.8  # white paper


def test_svg_opens_in_chromium(tmp_path, clean_folder):
    path, text, _, _ = _one_view(tmp_path, clean_folder)
    png = tmp_path / "chromium.png"
    r = chromium([f"--screenshot={png}", "--window-size=512,512", path.as_uri()], tmp_path / "profile")
    assert png.is_file(), r.stderr[-2000:]
    _check_picture(png, text)


@pytest.mark.skipif(shutil.which("inkscape") is None, reason="inkscape is not installed (apt-get install inkscape)")
def test_svg_opens_in_inkscape_and_its_hidden_layer_deletes(tmp_path, clean_folder):
    path, text, _, _ = _one_view(tmp_path, clean_folder)
    png = tmp_path / "inkscape.png"
    r = subprocess.run(["inkscape", "--export-type=png", f"--export-filename={png}", str(path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and png.is_file(), r.stderr[-2000:]
    _check_picture(png, text)
    kept = tmp_path / "visible-only.svg"
    r = subprocess.run(["inkscape", "--actions=select-by-id:hidden;delete-selection;"
                        f"export-filename:{kept};export-plain-svg;export-do", str(path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and kept.is_file(), r.stderr[-2000:]
    before, after = _paths(ET.fromstring(text)), _paths(ET.parse(kept).getroot())
    assert any(p["hidden"] for p in before)
    assert [(p["curve"], p["t"]) for p in after] == [(p["curve"], p["t"]) for p in before if not p["hidden"]]


@pytest.mark.slow
def test_svg_of_a_textured_result_matches_curves_json(tmp_path_factory):
    from result_helpers import shared_cache, smoke_result

    out = smoke_result(tmp_path_factory.mktemp("svg"), cache=shared_cache(tmp_path_factory))
    doc = json.loads((out / "curves.json").read_text())
    kinds = [_kind(c["stage"], c.get("texture", False)) for c in doc["curves"]]
    assert "texture" in kinds and "stage-1" in kinds and "stage-2" in kinds, kinds  # spot is textured
    cfg = Config.from_dict(__import__("tomllib").loads((out / "config.toml").read_text()))
    files = sorted((out / "svg").glob("*.svg"))
    assert len(files) == 24
    hidden_parts = 0
    for f in files:
        root = ET.parse(f).getroot()
        _check_document(root, stroke_width_px(cfg.eval.res, cfg.render.line_width_at_512))
        paths = _paths(root)
        assert {p["curve"] for p in paths} == set(range(len(kinds))), f.name
        for p in paths:
            assert p["kind"] == kinds[p["curve"]], (f.name, p)
            assert p["group"] == ("hidden-" if p["hidden"] else "") + kinds[p["curve"]]
            assert p["stage"] == str(doc["curves"][p["curve"]]["stage"])
        hidden_parts += sum(p["hidden"] for p in paths)
    assert hidden_parts > 0
