"""The final strokes (pipeline/stages/strokes.py) on analytic spheres of radius 0.8 (no Blender): red above the
equator and blue below (the colour edges are the equator: the candidates close it into a ring, the texture strokes
draw it; a mesh without an appearance only loses idle strokes), four dark spots (each drawn by one closed ring),
a smooth hue ramp (no texture stroke); the stage is the only one keyed by its settings."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from pipeline.geometry.curves import evaluate
from pipeline.render.targets import RenderSet
from tests.evidence.test_evidence_stability import make_scene
from tests.evidence.test_texture_evidence import sphere_images, write_render_folder
from tests.render.test_texture_lines import two_colour_sphere

K = 0.5523  # a quarter circle's cubic Bézier handle


def great_circle(r: float = 0.8) -> torch.Tensor:
    """(4, 4, 3) the circle x = 0 of radius ``r`` as four quarter Béziers: a geometric curve set."""
    out = []
    for q in range(4):
        a, b = q * np.pi / 2, (q + 1) * np.pi / 2
        p0, p3 = np.array([0, np.cos(a), np.sin(a)]), np.array([0, np.cos(b), np.sin(b)])
        t0, t3 = np.array([0, -np.sin(a), np.cos(a)]), np.array([0, -np.sin(b), np.cos(b)])
        out.append(r * np.stack([p0, p0 + K * t0, p3 - K * t3, p3]))
    return torch.tensor(np.stack(out), dtype=torch.float32)


def _cfg(n_curves: int = 12, **over):
    from pipeline.config import load_config

    return load_config("cpu", {"run.n_curves": n_curves, **{f"stage2.{k}": v for k, v in over.items()}})


@pytest.fixture(scope="module")
def case():
    """Cameras, textured and untextured render sets of the sphere, the texture lines and evidence, the raw arrays,
    the sphere's colour-edge points."""
    from pipeline.render.targets import render_texture_lines
    from pipeline.evidence.stability import texture_evidence

    cams, depth, sil, _eq = make_scene()
    alb, surf = sphere_images(cams, depth)
    lines = torch.from_numpy(sil.astype(np.float32))
    common = dict(cameras=cams, freestyle=lines, depth=torch.from_numpy(depth), freestyle_visible=lines,
                  surface=torch.from_numpy(surf.astype(np.float32)).permute(0, 3, 1, 2).contiguous())
    plain = RenderSet(**common)
    textured = RenderSet(**common, albedo=torch.from_numpy(alb.astype(np.float32)).permute(0, 3, 1, 2).contiguous())
    tex = render_texture_lines(textured, _cfg().render)
    ev = texture_evidence(textured, tex, radius_px=_cfg().evidence.radius_px)
    return plain, textured, tex, ev, (cams, depth, sil, alb, surf), sphere_edges()


def sphere_mesh() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    V, F, C = two_colour_sphere()
    return 0.8 * V, F, C


def sphere_edges() -> np.ndarray:
    from pipeline.mesh.colour_edges import texture_edge_points

    return texture_edge_points(*sphere_mesh()[:2], colors=sphere_mesh()[2])


def test_texture_candidates_lie_on_the_colour_border_and_close_it_into_a_ring(case):
    from pipeline.stages.strokes import texture_curves

    edges = case[5]
    assert len(edges) == 64 and np.abs(edges[:, 1]).max() < 1e-9     # the equator's edge midpoints
    cand, groups = texture_curves(edges, 0.02, None)
    assert len(cand) >= 2 and groups == [[list(range(len(cand))), True]]   # one closed border: one ring
    pts = evaluate(cand.double(), 32)
    assert float(pts[..., 1].abs().max()) < 0.01                       # on the equator
    assert float((pts.norm(dim=-1) - 0.8).abs().max()) < 0.03          # on the surface
    ends = cand[:, [0, 3]]
    assert torch.equal(ends[1:, 0], ends[:-1, 1]) and torch.equal(ends[0, 0], ends[-1, 1])  # connected, closed
    assert len(texture_curves(edges, 0.02, cand)[0]) == 0              # what is drawn is no candidate
    assert len(texture_curves(edges[:0], 0.02, great_circle())[0]) == 0


def _clean_folder_only(case):
    import tempfile
    from pathlib import Path

    d = Path(tempfile.mkdtemp())
    V, F, _ = sphere_mesh()
    np.savez(d / "mesh.npz", vertices=V, faces=F)                      # no colours, no texture
    return d


def _stage_folders(tmp_path, raw, textured: bool, uniform: bool = False, curves=None, appearance=None) -> dict:
    from pipeline.stages.optimize import write_curves

    cams, depth, sil, alb, surf = raw
    V, F, C = sphere_mesh()
    name = f"{int(textured)}{int(uniform)}{'' if appearance is None else 'a'}"
    render = write_render_folder(tmp_path / f"render{name}", cams, depth, sil[:, 0],
                                 alb if textured else None, surf)
    shutil.copytree(render / "freestyle_visible", render / "freestyle")   # the hidden-line lines: the same here
    clean = tmp_path / f"clean{name}"
    clean.mkdir()
    if appearance is not None:                                         # (V, F, uv, image): a textured sphere
        from PIL import Image

        V, F, uv, image = appearance
        np.savez(clean / "mesh.npz", vertices=V, faces=F, uv=uv)
        np.savez(clean / "render_mesh.npz", V=V, F=F, uv=uv)
        Image.fromarray((image * 255).round().astype(np.uint8)).save(clean / "texture.png")
    else:
        colour = {"colors": np.full_like(C, 0.6) if uniform else C} if textured else {}
        np.savez(clean / "mesh.npz", vertices=V, faces=F, **colour)
        np.savez(clean / "render_mesh.npz", V=V, F=F, **colour)
    polish = tmp_path / f"polish{name}"
    polish.mkdir()
    g = great_circle() if curves is None else curves
    write_curves(polish, g, [1] * (len(g) // 2) + [2] * (len(g) - len(g) // 2))
    return {"clean": clean, "render_train": render, "polish": polish}


def _run(inputs, tmp_path, **over):
    from pipeline.stages.registry import StageContext
    from pipeline.stages.strokes import STAGE

    out = tmp_path / f"out{len(list(tmp_path.iterdir()))}"
    out.mkdir()
    summary = STAGE.run(StageContext(cfg=_cfg(stroke_choice=True, **over), out=out, inputs=inputs))
    stage = json.loads((out / "stage.json").read_text())
    return summary, stage, json.loads((out / "curves.json").read_text())


@pytest.mark.parametrize("textured", [False, True])
def test_the_stage_keeps_strokes_that_pay_and_draws_the_colour_border(case, tmp_path, textured):
    from pipeline.stages.render import has_appearance
    from pipeline.stages.strokes import STAGE

    inputs = _stage_folders(tmp_path, case[4], textured)
    assert has_appearance(inputs["clean"]) == textured
    assert STAGE.input_names(_cfg(stroke_choice=True))[-1] == "polish"
    summary, stage, after = _run(inputs, tmp_path)
    before = json.loads((inputs["polish"] / "curves.json").read_text())
    record = stage["strokes"]
    kept = [c for c in before["curves"] if c in after["curves"]]
    n_geo = len(after["curves"]) - summary["texture_strokes"]
    assert after["curves"][:n_geo] == kept and len(after["curves"]) <= 12     # geometric strokes first, the budget
    assert all(g > 0 for g in record["gains"])                                # each stroke earns its place
    if not textured:
        assert summary["texture_strokes"] == 0 and stage["texture"]["stop"] == "no appearance"
        return
    n = summary["texture_strokes"]
    assert n >= 1 and stage["texture"]["texture_curves"] == list(range(n_geo, n_geo + n))
    tex = evaluate(torch.tensor(after["curves"][n_geo:]).double(), 32)
    assert float(tex[..., 1].abs().max()) < 0.01                               # on the equator
    assert record["f"][1] > record["f"][0]


def test_a_mesh_of_one_colour_gets_no_texture_stroke(case, tmp_path):
    inputs = _stage_folders(tmp_path, case[4], textured=True, uniform=True)
    summary, stage, _ = _run(inputs, tmp_path)
    assert summary["texture_strokes"] == 0 and stage["texture"]["colour_edge_points"] == 0


def _uv_sphere(texture, n_lon: int = 128, n_lat: int = 64, r: float = 0.8):
    """A lat-long sphere of radius ``r`` with equirectangular UVs (the seam's vertices doubled) and the image
    ``texture`` (H, W, 3): (V, F, uv, image)."""
    lon = np.linspace(0.0, 2 * np.pi, n_lon + 1)
    lat = np.linspace(0.0, np.pi, n_lat + 1)
    L, T = np.meshgrid(lon, lat)
    V = r * np.stack([np.sin(T) * np.cos(L), np.cos(T), np.sin(T) * np.sin(L)], -1).reshape(-1, 3)
    uv = np.stack([L / (2 * np.pi), 1.0 - T / np.pi], -1).reshape(-1, 2)
    F = []
    for i in range(n_lat):
        for j in range(n_lon):
            a, b, c, d = i * (n_lon + 1) + j, i * (n_lon + 1) + j + 1, (i + 1) * (n_lon + 1) + j, (i + 1) * (n_lon + 1) + j + 1
            F += [[a, b, d], [a, d, c]]
    F = np.asarray(F)
    nrm = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    area = np.linalg.norm(nrm, axis=1) > 1e-12
    F = F[area]
    flip = (nrm[area] * V[F].mean(axis=1)).sum(axis=1) < 0
    F[flip] = F[flip][:, ::-1]
    return V, F, uv, texture


SPOTS = [(0.3, 0.2), (1.9, -0.25), (3.5, 0.15), (5.0, -0.1)]   # (longitude, latitude) in radians


def _spot_texture(w: int = 1024, h: int = 512) -> np.ndarray:
    """White with four dark round spots (radius 0.22 rad on the sphere)."""
    lon = (np.arange(w) + 0.5) / w * 2 * np.pi
    lat = np.pi / 2 - (np.arange(h) + 0.5) / h * np.pi
    L, T = np.meshgrid(lon, lat)
    p = np.stack([np.cos(T) * np.cos(L), np.sin(T), np.cos(T) * np.sin(L)], -1)
    img = np.ones((h, w, 3))
    for lo, la in SPOTS:
        c = np.array([np.cos(la) * np.cos(lo), np.sin(la), np.cos(la) * np.sin(lo)])
        img[(p @ c) > np.cos(0.22)] = (0.1, 0.08, 0.05)
    return img


def _ramp_texture(w: int = 1024, h: int = 512) -> np.ndarray:
    """A smooth hue ramp once round the sphere (hue = longitude)."""
    import colorsys

    hue = (np.arange(w) + 0.5) / w
    row = np.array([colorsys.hsv_to_rgb(x, 0.8, 0.9) for x in hue])
    return np.repeat(row[None], h, axis=0)


def test_each_dark_spot_is_drawn_by_one_closed_ring(case, tmp_path):
    from pipeline.mesh.colour_edges import texture_edge_points

    app = _uv_sphere(_spot_texture())
    # the geometric curves: the silhouette circle of the views (a great circle through the poles)
    inputs = _stage_folders(tmp_path, case[4], textured=True, appearance=app)
    summary, stage, after = _run(inputs, tmp_path, n_curves=40, texture_max_line_loss=0.5)
    tex_idx = stage["texture"]["texture_curves"]
    tex = torch.tensor(after["curves"])[tex_idx].double()
    samples = evaluate(tex, 256).numpy()
    edges = texture_edge_points(*app)
    assert len(edges) > 200
    for lo, la in SPOTS:
        c = 0.8 * np.array([np.cos(la) * np.cos(lo), np.sin(la), np.cos(la) * np.sin(lo)])
        border = edges[np.linalg.norm(edges - c, axis=1) < 0.3]
        d = np.sqrt(((border[:, None] - samples.reshape(-1, 3)[None]) ** 2).sum(-1)).min(1)
        assert (d <= 0.02).mean() >= 0.8                                       # its border drawn
        mine = [k for k in range(len(tex)) if np.linalg.norm(samples[k].mean(0) - c) < 0.3]
        ends = tex[mine][:, [0, 3]].numpy()
        # one closed ring: every end meets exactly one other stroke's end, and the strokes form one cycle
        start, stop = ends[:, 0], ends[:, 1]
        nxt = [int(np.argmin(np.linalg.norm(start - e, axis=1))) for e in stop]
        assert all(np.linalg.norm(start[n] - e) < 1e-6 for n, e in zip(nxt, stop))
        seen, k = set(), 0
        while k not in seen:
            seen.add(k)
            k = nxt[k]
        assert len(seen) == len(mine) >= 2


def test_a_smooth_hue_ramp_gets_no_texture_stroke(case, tmp_path):
    from pipeline.mesh.colour_edges import texture_edge_points

    app = _uv_sphere(_ramp_texture())
    inputs = _stage_folders(tmp_path, case[4], textured=True, appearance=app)
    summary, stage, _ = _run(inputs, tmp_path, **{"texture_max_line_loss": 0.5})
    assert summary["texture_strokes"] == 0 and stage["texture"]["salient_points"] == 0
    assert stage["texture"]["colour_edge_points"] == len(texture_edge_points(*app))


def test_only_the_final_strokes_and_the_evaluation_see_the_stroke_and_texture_settings():
    from pipeline.config import load_config
    from pipeline.stages import keys_for
    from pipeline.stages.strokes import final_curves_stage

    ext = {"mesh": "m" * 16, "keypoints": "", "encoder_stage1": "lines", "encoder_stage2": "lines"}
    on = load_config("cpu", {"stage2.stroke_choice": True})
    off = load_config("cpu", {"stage2.stroke_choice": False})
    a, b = keys_for(on, ext), keys_for(off, ext)
    assert final_curves_stage(on) == "strokes" and final_curves_stage(off) == "polish"
    assert set(a) - set(b) == {"strokes"} and set(b) <= set(a)
    assert {n for n in b if a[n] != b[n]} == {"eval"}          # the geometric curves: the same stages, same keys
    for key, value in (("stage2.texture_max_line_loss", 0.01), ("stage2.stroke_min_gain", 0.001),
                       ("stage2.texture_min_contrast", 0.5)):
        c = keys_for(load_config("cpu", {key: value}), ext)
        assert {n for n in a if a[n] != c[n]} == {"strokes", "eval"}


def test_the_keypoints_read_the_texture_lines_of_a_textured_mesh(case):
    """The weight-free keypoints' evidence feature: kind 1 becomes the albedo's colour border (the equator) for a mesh
    with an appearance; the geometry kind and a mesh without one keep the line evidence stage's."""
    from pipeline.evidence.stability import evidence_from_arrays
    from pipeline.render.targets import canny_ink
    from pipeline.stages.keypoints import appearance_evidence

    plain, textured, _tex, _ev, (cams, depth, sil, _alb, _surf), _edges = case
    r = _cfg().render
    shading = canny_ink(textured.surface, sigma=r.canny_sigma, low=r.canny_low, high=r.canny_high).numpy()
    stage_ev = evidence_from_arrays(sil, depth, cams, canny_ink=shading)      # what LineEvidence writes
    assert appearance_evidence(stage_ev, plain, _cfg()) is stage_ev
    ev = appearance_evidence(stage_ev, textured, _cfg())
    geo = ev["kind"] == 0
    assert np.array_equal(ev["points"][geo], stage_ev["points"][stage_ev["kind"] == 0])
    tex = ev["points"][~geo]
    assert len(tex) > 100 and np.abs(tex[:, 1]).max() < 0.04                 # the equator, not the shading


def _box_on_plane():
    """The lines of a box standing on a large plane (its 12 edges and the plane's border, hidden parts drawn as the
    hidden-line renders draw them) and the geometric curves of a run: those lines, a second stroke on one box
    edge and four dashes lying on the plane, off every line (what the coverage term used to buy)."""
    from tests.optimize.test_select import _segment

    y0, s, h, p = -0.35, 0.22, 0.45, 0.9
    bottom = [(-s, y0, -s), (s, y0, -s), (s, y0, s), (-s, y0, s)]
    top = [(x, y0 + h, z) for x, _, z in bottom]
    edges = [_segment(bottom[i], bottom[(i + 1) % 4]) for i in range(4)] + \
        [_segment(top[i], top[(i + 1) % 4]) for i in range(4)] + [_segment(bottom[i], top[i]) for i in range(4)]
    rim = [(-p, y0, -p), (p, y0, -p), (p, y0, p), (-p, y0, p)]
    border = [_segment(rim[i], rim[(i + 1) % 4]) for i in range(4)]
    dup = [_segment((-s + 0.004, y0 + h, -s), (s - 0.004, y0 + h, -s))]
    dashes = [_segment((x - 0.12, y0, z), (x + 0.12, y0, z)) for x, z in ((-0.55, -0.5), (0.55, 0.45), (0.5, -0.55),
                                                                          (-0.5, 0.55))]
    lines = torch.tensor(edges + border, dtype=torch.float32)
    return lines, torch.tensor(edges + border + dup + dashes, dtype=torch.float32), (y0, s, p)


def test_a_box_on_a_large_plane_keeps_no_stroke_inside_the_plane(tmp_path):
    from pipeline.render.curves import render_curves
    from pipeline.stages.optimize import write_curves

    cams, _depth, _sil, _eq = make_scene()
    lines, curves, (y0, s, p) = _box_on_plane()
    ink = render_curves(lines, cams, width_at_512=3.0)[:, 0].numpy()
    render = write_render_folder(tmp_path / "render", cams, np.full((len(cams), cams[0].res, cams[0].res), np.inf,
                                                                    np.float32), (ink > 0.5).astype(np.float32))
    shutil.copytree(render / "freestyle_visible", render / "freestyle")
    clean = tmp_path / "clean"
    clean.mkdir()
    np.savez(clean / "mesh.npz", vertices=np.eye(3), faces=np.array([[0, 1, 2]]))
    np.savez(clean / "render_mesh.npz", V=np.eye(3), F=np.array([[0, 1, 2]]))
    polish = tmp_path / "polish"
    polish.mkdir()
    write_curves(polish, curves, [1] * 10 + [2] * (len(curves) - 10))
    summary, stage, after = _run({"clean": clean, "render_train": render, "polish": polish}, tmp_path,
                                 n_curves=len(curves))
    kept = torch.tensor(after["curves"]).double()
    pts = evaluate(kept, 32).numpy()
    on_plane = np.abs(pts[..., 1] - y0) < 0.01
    ring = np.maximum(np.abs(pts[..., 0]), np.abs(pts[..., 2]))       # the square "radius" on the plane
    inside = on_plane & (ring < p - 0.1) & (ring > s + 0.1)
    assert not inside.any(axis=1).any()                                # no stroke inside the plane
    assert 16 - 1 <= len(kept) <= 16                                   # the box and the border; the second stroke leaves
    assert set(stage["strokes"]["removed"]) >= {17, 18, 19, 20}


def test_no_texture_stroke_runs_along_a_line_a_geometric_stroke_draws(case, tmp_path):
    """The colour border is the equator; a geometric curve already on it leaves no texture stroke to draw it again."""
    t = np.linspace(0, 2 * np.pi, 5)
    ring = []
    for a, b in zip(t[:-1], t[1:]):                       # the equator as four quarter Béziers
        p0, p3 = np.array([np.cos(a), 0, np.sin(a)]), np.array([np.cos(b), 0, np.sin(b)])
        t0, t3 = np.array([-np.sin(a), 0, np.cos(a)]), np.array([-np.sin(b), 0, np.cos(b)])
        ring.append(0.8 * np.stack([p0, p0 + K * t0, p3 - K * t3, p3]))
    curves = torch.cat([great_circle(), torch.tensor(np.stack(ring), dtype=torch.float32)])
    inputs = _stage_folders(tmp_path, case[4], textured=True, curves=curves)
    summary, stage, _ = _run(inputs, tmp_path, n_curves=12, texture_max_line_loss=0.5)
    assert summary["texture_strokes"] == 0 and stage["strokes"].get("candidates", 0) == 0


def test_a_looping_stroke_gets_trimmed_copies_that_do_not_loop():
    from pipeline.geometry.cameras import view_grid
    from pipeline.geometry.curves import evaluate
    from pipeline.optimize.select import curve_loops
    from pipeline.stages.strokes import trimmed_copies

    views = view_grid(3, 12, (0.0, 30.0), 2.2, 60.0, 128)
    # a cubic whose control polygon crosses itself: a loop from above; a plain arc beside it
    loop = [(-0.5, 0.0, 0.2), (0.9, 0.0, -0.5), (-0.9, 0.0, -0.5), (0.5, 0.0, 0.2)]
    arc = [(-0.5, 0.3, 0.0), (-0.2, 0.5, 0.0), (0.2, 0.5, 0.0), (0.5, 0.3, 0.0)]
    curves = torch.tensor([loop, arc], dtype=torch.float32)
    looped = curve_loops(curves, views, per_view=True)
    assert looped[:, 0].any() and not looped[:, 1].any()
    pieces, parents = trimmed_copies(curves, views)
    assert parents and set(parents) == {0}
    assert not curve_loops(pieces, views, per_view=True).any()
    # each copy is a piece of its curve: its points lie on the curve's dense samples
    dense = evaluate(curves[:1].double(), 4001)[0]
    for p in evaluate(pieces.double(), 33):
        assert torch.cdist(p, dense).min(dim=1).values.max() < 2e-3
