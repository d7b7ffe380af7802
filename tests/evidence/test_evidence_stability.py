"""Multi-view stability of lifted evidence on an analytic sphere (no Blender): a texture line painted
on the surface (the equator) is stable, the sliding silhouette is not; evidence.npz and its picture."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from pipeline.evidence.lift import camera_arrays, project_np
from pipeline.evidence.stability import (EVIDENCE_KEYS, KIND_GEOMETRY, KIND_TEXTURE, evidence_from_arrays,
                                         evidence_picture, read_evidence, stability, voxel_downsample,
                                         write_evidence)
from pipeline.geometry.cameras import make_camera

RES = 128


def sphere_depth(cam, radius=0.8):
    """Analytic planar depth of a sphere at the origin (inf = background)."""
    c2w, _w2c, f, res = camera_arrays([cam])
    j, i = np.meshgrid(np.arange(res), np.arange(res))
    dirs = np.stack([(j + 0.5 - res / 2) / f, -(i + 0.5 - res / 2) / f, -np.ones((res, res))], -1) @ c2w[0, :3, :3].T
    o = c2w[0, :3, 3]
    a, b, c = (dirs * dirs).sum(-1), 2 * dirs @ o, o @ o - radius ** 2
    disc = b * b - 4 * a * c
    s = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    return np.where(disc > 0, s, np.inf).astype(np.float32)


def make_scene():
    """16 views of the analytic sphere: depth maps, silhouette ink and the painted equator's ink."""
    cams = [make_camera(e, a + (22.5 if e > 20 else 0.0), res=RES) for e in (10.0, 35.0) for a in range(0, 360, 45)]
    depth = np.stack([sphere_depth(c) for c in cams])
    _c2w, w2c, f, res = camera_arrays(cams)
    sil = np.zeros_like(depth)
    eq = np.zeros_like(depth)
    t = np.linspace(0, 2 * np.pi, 4000, endpoint=False)
    equator = 0.8 * np.stack([np.cos(t), np.zeros_like(t), np.sin(t)], 1)
    for k in range(len(cams)):
        fin = np.isfinite(depth[k])
        inner = fin.copy()
        inner[1:-1, 1:-1] &= fin[:-2, 1:-1] & fin[2:, 1:-1] & fin[1:-1, :-2] & fin[1:-1, 2:]
        grown = fin.copy()
        grown[1:-1, 1:-1] |= fin[:-2, 1:-1] | fin[2:, 1:-1] | fin[1:-1, :-2] | fin[1:-1, 2:]
        sil[k] = grown & ~inner                                 # silhouette: 2 px across the boundary
        uv, d = project_np(equator, w2c[k], f, res)
        r, c = uv[:, 1].astype(int), uv[:, 0].astype(int)
        vis = d <= depth[k][r, c] * 1.001
        eq[k][r[vis], c[vis]] = 1.0                             # the painted equator, where visible
    return cams, depth, sil[:, None], eq[:, None]


@pytest.fixture(scope="module")
def scene():
    return make_scene()


def test_painted_line_is_stable_silhouette_is_not(scene):
    cams, depth, sil, eq = scene
    ev = evidence_from_arrays(sil, depth, cams, canny_ink=eq)
    assert set(EVIDENCE_KEYS) <= set(ev)
    P = len(ev["points"])
    assert all(len(ev[k]) == P for k in EVIDENCE_KEYS)
    assert ev["points"].dtype == np.float32 and ev["kind"].dtype == np.int8
    geo, tex = ev["kind"] == KIND_GEOMETRY, ev["kind"] == KIND_TEXTURE
    assert geo.sum() > 300 and tex.sum() > 100
    r = np.linalg.norm(ev["points"], axis=1)
    assert np.abs(r - 0.8).max() < 0.02                          # on the surface
    assert np.abs(ev["points"][tex, 1]).max() < 0.03             # texture points on the equator
    s = ev["stability"]
    assert np.median(s[tex]) > 0.8, np.median(s[tex])
    assert np.median(s[geo]) < 0.3, np.median(s[geo])
    assert ((0 <= s) & (s <= 1)).all() and (s[ev["seen"] == 0] == 0).all()
    # Normals: radial on a sphere.
    nz = np.abs(ev["normals"]).sum(1) > 0
    assert nz.mean() > 0.9
    cos = (ev["normals"][nz] * ev["points"][nz]).sum(1) / r[nz]
    assert np.median(cos) > 0.99


def test_image_test_alone_is_fooled_by_foreshortening(scene):
    """Without the incidence and depth checks the sliding silhouette looks stable (why they exist)."""
    cams, depth, sil, _eq = scene
    with_checks = evidence_from_arrays(sil, depth, cams)
    image_only = evidence_from_arrays(sil, depth, cams, line_rel_tol=None, max_incidence_deg=None)
    assert np.median(image_only["stability"]) > 0.4
    assert np.median(with_checks["stability"]) < 0.2


def test_seen_counts_respect_occlusion(scene):
    cams, depth, sil, _eq = scene
    masks = sil[:, 0] > 0.5
    front = np.array([[0.0, 0.0, 0.8]])                          # seen by the views on the +z side only
    _s, seen, _near = stability(front, masks, depth, cams)
    eyes = np.stack([c.eye for c in cams])
    # +z point at the sphere: visible where the eye is above the tangent plane z = 0.8.
    assert seen[0] == int((eyes[:, 2] > 0.8).sum())


def test_voxel_downsample_merges_duplicates():
    p = np.array([[0.0, 0.0, 0.0], [0.001, 0.0, 0.0], [0.5, 0.5, 0.5]], dtype=np.float32)
    n = np.array([[0, 0, 1], [0, 0, 1], [0, 0, 0]], dtype=np.float32)
    v = np.array([3, 7, 1], dtype=np.int32)
    q, m, w, cnt = voxel_downsample(p, n, v, 0.01)
    assert len(q) == 2 and sorted(cnt.tolist()) == [1, 2]
    i = int(np.argmax(cnt))
    assert np.allclose(q[i], [0.0005, 0, 0]) and np.allclose(m[i], [0, 0, 1]) and w[i] == 3
    assert (m[1 - i] == 0).all()


def test_write_read_and_picture(scene, tmp_path):
    cams, depth, sil, eq = scene
    ev = evidence_from_arrays(sil, depth, cams, canny_ink=eq)
    path = write_evidence(tmp_path / "sub" / "evidence.npz", ev)
    back = read_evidence(path)
    for k in EVIDENCE_KEYS:
        assert np.array_equal(back[k], ev[k])
    png = evidence_picture(ev, cams[:3], tmp_path / "evidence.png", depth=depth[:3], background=sil[:3], scale=2)
    img = np.asarray(Image.open(png).convert("RGB")).astype(int)
    assert img.shape[1] >= 3 * 2 * RES and img.shape[0] >= 2 * RES
    panel = img[4:4 + 2 * RES, 4:4 + 2 * RES]
    red = (panel[..., 0] > 180) & (panel[..., 2] < 80)
    blue = (panel[..., 2] > 180) & (panel[..., 0] < 80)
    assert red.sum() > 20 and blue.sum() > 20                    # stable equator red, silhouette blue
    with pytest.raises(ValueError):
        write_evidence(tmp_path / "bad.npz", {"points": ev["points"]})
