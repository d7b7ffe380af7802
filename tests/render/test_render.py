"""Blender renders (pipeline/render) checked pixel by pixel against the torch camera convention.

Two worker runs on spot (5.8k faces, 3 views each; in a clone without the shared meshes its procedural
stand-in, a textured toy of 8k faces) cover everything: textured, all kinds, hidden lines on; and grey,
visible lines only. Both are slow tests (a Blender process each). The reference is a z-buffer of the mesh triangles projected
with :func:`pipeline.cameras.project`, sampled at pixel centres.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from scipy import ndimage

from pipeline.geometry.cameras import apply_normalization, make_camera, normalization, project
from pipeline.render import RenderSettings, render_views

RES = 160
# Asymmetric views (a mirrored image would not match), including one from below.
VIEWS = [(10.0, 0.0), (30.0, 125.0), (-20.0, 250.0)]


def zbuffer(vertices: np.ndarray, faces: np.ndarray, cam) -> np.ndarray:
    """(res, res) planar depth of the nearest triangle at each pixel centre (inf = background).

    Vectorised over triangles: each one tests the pixel centres of its bounding box. Perspective-
    correct depth: 1/z is affine in screen space, so it is interpolated with the 2D barycentrics.
    """
    res = cam.res
    uv, depth = project(torch.as_tensor(vertices, dtype=torch.float64), [cam])
    uv, depth = uv[0].numpy(), depth[0].numpy()
    assert depth.min() > 0
    tri_uv, tri_iz = uv[faces], 1.0 / depth[faces]                  # (F, 3, 2), (F, 3)
    lo = np.clip(np.ceil(tri_uv.min(1) - 0.5), 0, res).astype(int)   # first pixel index whose centre may be inside
    hi = np.clip(np.floor(tri_uv.max(1) - 0.5), -1, res - 1).astype(int)
    span = np.maximum(hi - lo + 1, 0)
    zbuf = np.full(res * res, np.inf)
    for sw in np.unique(np.maximum(span[:, 0], span[:, 1])):        # group triangles by box size
        if sw == 0:
            continue
        sel = np.flatnonzero(np.maximum(span[:, 0], span[:, 1]) == sw)
        oj, oi = np.meshgrid(np.arange(sw), np.arange(sw))
        cols = lo[sel, 0, None] + oj.ravel()[None]                  # (n, sw*sw)
        rows = lo[sel, 1, None] + oi.ravel()[None]
        px, py = cols + 0.5, rows + 0.5
        a, b, c = (tri_uv[sel, k] for k in range(3))
        area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        ok_area = np.abs(area) > 1e-12
        area = np.where(ok_area, area, 1.0)[:, None]
        w0 = ((b[:, 0, None] - px) * (c[:, 1, None] - py) - (b[:, 1, None] - py) * (c[:, 0, None] - px)) / area
        w1 = ((c[:, 0, None] - px) * (a[:, 1, None] - py) - (c[:, 1, None] - py) * (a[:, 0, None] - px)) / area
        w2 = 1.0 - w0 - w1
        inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0) & ok_area[:, None] & (cols < res) & (rows < res)
        iz = tri_iz[sel]
        z = 1.0 / (w0 * iz[:, 0, None] + w1 * iz[:, 1, None] + w2 * iz[:, 2, None])
        np.minimum.at(zbuf, (rows * res + cols)[inside], z[inside])
    return zbuf.reshape(res, res)


def ink(png: Path) -> np.ndarray:
    img = Image.open(png)
    assert img.mode == "L", img.mode
    return 1.0 - np.asarray(img, dtype=np.float64) / 255.0


@pytest.fixture(scope="module")
def spot(tmp_path_factory):
    import trimesh

    from conftest import shared_mesh

    obj = shared_mesh("spot")
    (tex,) = obj.parent.glob("*.png")
    m = trimesh.load(obj, process=False)
    center, scale = normalization(m.vertices)
    v = apply_normalization(m.vertices, center, scale)
    f = np.asarray(m.faces, dtype=np.int64)
    npz = tmp_path_factory.mktemp("mesh") / "spot.npz"
    np.savez(npz, vertices=v, faces=f, uv=np.asarray(m.visual.uv, dtype=np.float64))
    cams = [make_camera(e, a, res=RES) for e, a in VIEWS]
    return {"npz": npz, "tex": tex, "v": v, "f": f, "cams": cams, "welded": len(np.unique(v, axis=0)),
            "ref": [zbuffer(v, f, c) for c in cams]}


@pytest.fixture(scope="module")
def textured(spot, tmp_path_factory):
    out = tmp_path_factory.mktemp("render") / "textured"
    calls = []
    settings = RenderSettings(res=RES, line_width_px=1.3, hidden_lines=True)
    result = render_views(spot["npz"], spot["cams"], out, settings=settings, texture=spot["tex"],
                          progress=lambda d, n: calls.append((d, n)), timeout_s=300)
    return {"out": out, "result": result, "calls": calls}


@pytest.fixture(scope="module")
def grey_visible(spot, tmp_path_factory):
    out = tmp_path_factory.mktemp("render") / "grey"
    settings = RenderSettings(res=RES, line_width_px=1.3, hidden_lines=False)
    result = render_views(spot["npz"], spot["cams"], out, settings=settings, kinds=("freestyle", "surface"),
                          threads=1, timeout_s=300)
    return {"out": out, "result": result}


@pytest.mark.slow
def test_output_layout_and_result(spot, textured):
    out, r = textured["out"], textured["result"]
    n = len(VIEWS)
    assert sorted(p.name for p in (out / "freestyle").iterdir()) == [f"{i:04d}.png" for i in range(n)]
    assert sorted(p.name for p in (out / "surface").iterdir()) == [f"{i:04d}.png" for i in range(n)]
    assert sorted(p.name for p in (out / "depth").iterdir()) == [f"{i:04d}.npy" for i in range(n)]
    assert not (out / "_depth_exr").exists()
    assert (out / "render.log").is_file() and (out / "contact_sheet.png").is_file()
    meta = json.loads((out / "cameras.json").read_text())
    assert meta["kinds"] == ["freestyle", "surface", "depth"]
    assert meta["blender"].startswith("5.")
    assert meta["settings"]["res"] == RES and meta["settings"]["hidden_lines"] is True
    assert [(c["elev"], c["azim"], c["res"]) for c in meta["cameras"]] == [(e, a, RES) for e, a in VIEWS]
    assert r["views"] == n and r["images"] == 3 * n and set(r["seconds"]) == {"freestyle", "surface", "depth"}
    # trimesh split spot's vertices at UV seams (3225); the worker welds them back (2930 positions).
    assert len(spot["v"]) > spot["welded"] and r["vertices"] == spot["welded"] and r["faces"] == len(spot["f"])
    assert textured["calls"] == [(i, 3 * n) for i in range(1, 3 * n + 1)]
    sheet = Image.open(out / "contact_sheet.png")
    assert sheet.height >= RES and sheet.width >= 2 * n * RES


@pytest.mark.slow
def test_blender_silhouette_matches_torch_projection(spot, textured):
    for i, ref in enumerate(spot["ref"]):
        z = np.load(textured["out"] / "depth" / f"{i:04d}.npy")
        assert z.dtype == np.float32 and z.shape == (RES, RES)
        a, b = np.isfinite(z), np.isfinite(ref)
        assert 0.05 < b.mean() < 0.6
        iou = (a & b).sum() / (a | b).sum()
        assert iou >= 0.98, (i, iou)


@pytest.mark.slow
def test_blender_depth_matches_torch_depth(spot, textured):
    for i, ref in enumerate(spot["ref"]):
        z = np.load(textured["out"] / "depth" / f"{i:04d}.npy").astype(np.float64)
        both = np.isfinite(z) & np.isfinite(ref)
        diff = np.abs(z[both] - ref[both])
        assert diff.mean() < 0.01, (i, diff.mean())
        assert np.median(diff) < 1e-3, (i, np.median(diff))
        # Depth is planar (along the axis), in the camera's range for the unit sphere.
        assert 2.2 - 1.0 - 1e-3 < z[both].min() and z[both].max() < 2.2 + 1.0 + 1e-3


@pytest.mark.slow
def test_freestyle_is_black_lines_on_pure_white(spot, textured):
    for i, ref in enumerate(spot["ref"]):
        png = textured["out"] / "freestyle" / f"{i:04d}.png"
        a = np.asarray(Image.open(png))
        assert Image.open(png).mode == "L" and a.shape == (RES, RES)
        assert a.min() == 0 and a.max() == 255
        # Pure white wherever no line can be: away from the shape (its silhouette dilated by the stroke).
        near = ndimage.binary_dilation(np.isfinite(ref), iterations=3)
        assert (a[~near] == 255).all()
        dark = (a < 128).mean()
        assert 0.005 < dark < 0.15, (i, dark)
        # The outline is drawn where the torch camera puts it: nearly every silhouette-boundary
        # pixel has ink within 1 px.
        sil = np.isfinite(ref)
        boundary = sil & ~ndimage.binary_erosion(sil)
        inked = ndimage.binary_dilation(a < 160, iterations=1)
        assert inked[boundary].mean() > 0.9, (i, inked[boundary].mean())


@pytest.mark.slow
def test_hidden_lines_add_ink(textured, grey_visible):
    for i in range(len(VIEWS)):
        hidden = ink(textured["out"] / "freestyle" / f"{i:04d}.png")
        visible = ink(grey_visible["out"] / "freestyle" / f"{i:04d}.png")
        assert hidden.sum() > 1.15 * visible.sum(), (i, hidden.sum(), visible.sum())
        # Visible lines are (up to anti-aliasing) a subset of all lines.
        assert (visible > 0.5)[hidden < 0.05].mean() < 0.02


@pytest.mark.slow
def test_surface_renders(spot, textured, grey_visible):
    for i, ref in enumerate(spot["ref"]):
        tex = np.asarray(Image.open(textured["out"] / "surface" / f"{i:04d}.png"), dtype=np.float64)
        grey = np.asarray(Image.open(grey_visible["out"] / "surface" / f"{i:04d}.png"), dtype=np.float64)
        assert tex.shape == grey.shape == (RES, RES, 3)
        sil = np.isfinite(ref)
        near = ndimage.binary_dilation(sil, iterations=2)
        for img in (tex, grey):
            for corner in (img[0, 0], img[0, -1], img[-1, 0], img[-1, -1]):
                assert (corner == 255).all()
            assert (img[~near] == 255).all()               # white background, no lines
        # Grey: untinted, lit (not flat, not white) inside the silhouette.
        inner = ndimage.binary_erosion(sil, iterations=2)
        g = grey[inner]
        assert np.abs(g[:, 0] - g[:, 2]).max() <= 2
        assert 80 < g.mean() < 220 and g.std() > 8 and (g.mean(1) < 250).mean() > 0.98
        # Texture: coloured (spot's snout / horns), dark patches, different from the grey view.
        t = tex[inner]
        assert np.abs(t - g).mean() > 15
        assert (t.mean(1) < 90).mean() > 0.02
        assert (np.abs(t[:, 0] - t[:, 2]) > 20).mean() > 0.05          # warm-tinted texture, not grey


def test_bad_inputs(tmp_path, spot):
    cams = spot["cams"][:1]
    no_uv = tmp_path / "no_uv.npz"
    np.savez(no_uv, vertices=spot["v"], faces=spot["f"])
    with pytest.raises(ValueError, match="uv"):
        render_views(no_uv, cams, tmp_path / "o1", settings=RenderSettings(res=32), texture=spot["tex"])
    with pytest.raises(ValueError, match="kinds"):
        render_views(no_uv, cams, tmp_path / "o2", settings=RenderSettings(res=32), kinds=("lines",))
    with pytest.raises(ValueError, match="edge_types"):
        render_views(spot["npz"], cams, tmp_path / "o4", settings=RenderSettings(res=32, edge_types=("outline",)))
    with pytest.raises(FileNotFoundError):
        render_views(tmp_path / "missing.npz", cams, tmp_path / "o3", settings=RenderSettings(res=32))


@pytest.mark.slow
def test_worker_failure_raises_with_log_tail(tmp_path, spot):
    bad = tmp_path / "bad.npz"
    np.savez(bad, vertices=spot["v"][:10], faces=spot["f"][:20])   # indices out of range
    with pytest.raises(RuntimeError, match="face indices out of range") as err:
        render_views(bad, spot["cams"][:1], tmp_path / "out", settings=RenderSettings(res=32))
    assert "render.log" in str(err.value)
    assert (tmp_path / "out" / "render.log").is_file()


@pytest.mark.slow
def test_timeout_kills_the_worker(tmp_path, spot):
    with pytest.raises(RuntimeError, match="timed out"):
        render_views(spot["npz"], spot["cams"], tmp_path / "out", settings=RenderSettings(res=RES), timeout_s=0.3)
