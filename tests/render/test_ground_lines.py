"""The training drawings a scan reads by (pipeline/render/ground_lines.py, the chain-length filter of the Freestyle
passes): a scan's cut through its ground is no line; chains of a few pixels are not drawn."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh
from PIL import Image

from pipeline.geometry.cameras import make_camera, project
from pipeline.mesh.clean import clean_mesh, write_clean_mesh
from pipeline.render import RenderSettings, render_views
from pipeline.render.ground_lines import MAX_BELOW, border_masks, erase_ground_borders, ground_borders, ground_height

N = 20  # the bench: N x N cells over [-1, 1]^2 at y = 0


def _bench(n: int = N) -> tuple[np.ndarray, np.ndarray]:
    g = np.linspace(-1.0, 1.0, n + 1)
    x, z = np.meshgrid(g, g)
    V = np.stack([x.ravel(), np.zeros(x.size), z.ravel()], axis=1)
    q = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)[:-1, :-1].ravel()
    return V, np.concatenate([np.stack([q, q + n + 1, q + 1], 1), np.stack([q + 1, q + n + 1, q + n + 2], 1)])


def _scene(legs: bool = False, tilt_deg: float = 0.0) -> trimesh.Trimesh:
    """The bench with a box standing on it (closed: no border) and an open tube held above it (its rims are
    borders off the ground); with ``legs`` four boxes hang under the bench (a seat, not a ground)."""
    V, F = _bench()
    parts = [trimesh.Trimesh(V, F, process=False)]
    box = trimesh.creation.box(extents=(0.5, 0.4, 0.4))
    box.apply_translation((0.3, 0.2, -0.2))
    tube = trimesh.creation.annulus(r_min=0.19, r_max=0.2, height=0.3, sections=24)
    tube = trimesh.Trimesh(tube.vertices, tube.faces[np.abs(tube.triangles_center[:, 2]) < 0.149])  # no end rings
    tube.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
    tube.apply_translation((-0.5, 0.8, 0.4))
    parts += [box, tube]
    for sx in (-0.8, 0.8) if legs else ():
        for sz in (-0.8, 0.8):
            leg = trimesh.creation.box(extents=(0.15, 1.2, 0.15))
            leg.apply_translation((sx, -0.61, sz))
            parts.append(leg)
    m = trimesh.util.concatenate(parts)
    a = np.radians(tilt_deg)
    m.vertices = m.vertices @ np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]]).T
    return m


def _perimeter() -> set[tuple[tuple[float, ...], tuple[float, ...]]]:
    """The bench's border edges, counted independently: consecutive grid points along the four sides."""
    g = np.linspace(-1.0, 1.0, N + 1)
    sides = [[(x, 0.0, -1.0) for x in g], [(x, 0.0, 1.0) for x in g], [(-1.0, 0.0, z) for z in g],
             [(1.0, 0.0, z) for z in g]]
    return {tuple(sorted((tuple(np.round(a, 6)), tuple(np.round(b, 6))))) for s in sides for a, b in zip(s, s[1:])}


def test_the_border_on_the_ground_is_the_benchs_and_not_the_tubes():
    m = _scene()
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    # a UV seam splits the vertices of the bench's left half: a textured render copy's seams are no border
    V2 = np.concatenate([V, V[: (N + 1) ** 2]])
    F2 = F.copy()
    left = (F < (N + 1) ** 2).all(axis=1) & (V[F][:, :, 0].mean(axis=1) < 0)
    F2[left] += len(V)
    for verts, faces in ((V, F), (V2, F2)):
        seg = ground_borders(verts, faces, 0.0)
        got = {tuple(sorted((tuple(np.round(a, 6)), tuple(np.round(b, 6))))) for a, b in seg}
        assert got == _perimeter()
    assert len(ground_borders(V, F, 0.65)) == 2 * 24       # the tube walls' lower rims, for the plane y = 0.65
    ball = trimesh.creation.icosphere(2)
    assert ground_borders(np.asarray(ball.vertices), np.asarray(ball.faces), -1.0).shape == (0, 2, 3)   # closed


def test_a_levelled_ground_is_found_and_a_seat_or_no_plane_is_not(tmp_path):
    path = tmp_path / "bench.obj"
    _scene(tilt_deg=20.0).export(path)
    res = clean_mesh(path, remove_interior=False)
    h = ground_height(res.meta)
    on_bench = np.abs(res.vertices[:, 1] - np.median(res.vertices[:, 1])) < 1e-3   # most vertices are the bench's
    assert on_bench.sum() >= (N + 1) ** 2 and h == pytest.approx(np.median(res.vertices[on_bench, 1]), abs=2e-3)
    assert ground_height(json.loads(json.dumps(res.meta))) == h           # as read back from mesh_meta.json
    assert ground_height(clean_mesh(path, remove_interior=False, ground_share=0.0).meta) is None
    seat = tmp_path / "seat.obj"
    _scene(legs=True).export(seat)
    g = clean_mesh(seat, remove_interior=False).meta
    assert g["ground"]["below"] > MAX_BELOW and ground_height(g) is None


def test_the_masks_follow_the_projection_and_the_depth_test():
    cam = make_camera(35.0, 80.0, res=96)              # the segment runs across the image, a little slanted
    seg = np.array([[[-0.6, 0.0, 0.5], [0.6, 0.0, 0.5]]])
    w2c = cam.world_to_cam()
    pix = []
    for p in np.linspace(seg[0, 0], seg[0, 1], 9):              # the pinhole, computed here from the matrices
        x, y, z = (w2c @ np.r_[p, 1.0])[:3]
        pix.append((int(cam.res / 2 - cam.focal_px * y / -z), int(cam.res / 2 + cam.focal_px * x / -z), -z))
    open_sky = np.full((96, 96), np.inf, np.float32)
    seen, every = border_masks(seg, cam, open_sky, 1.3)
    assert np.array_equal(seen, every) and all(every[r, c] for r, c, _ in pix)
    assert every.sum() < 12 * max(abs(pix[0][0] - pix[-1][0]), abs(pix[0][1] - pix[-1][1]))   # a thin stroke
    wall = open_sky.copy()
    wall[:, :48] = 0.5 * min(d for *_, d in pix)                 # something nearer covers the left half
    seen, every2 = border_masks(seg, cam, wall, 1.3)
    assert np.array_equal(every2, every)
    assert not seen[:, :45].any() and seen[:, 52:].sum() > 0.8 * every[:, 52:].sum() > 0


def _render(tmp_path, name, mesh, kinds, settings):
    clean = tmp_path / f"clean-{name}"
    path = tmp_path / f"{name}.obj"
    mesh.export(path)
    write_clean_mesh(clean_mesh(path, remove_interior=False), clean)
    cams = [make_camera(25.0, a, res=96) for a in (30.0, 150.0)]
    out = tmp_path / f"r-{name}"
    render_views(clean / "render_mesh.npz", cams, out, settings=settings, kinds=kinds, threads=1)
    read = lambda kind, i: np.asarray(Image.open(out / kind / f"{i:04d}.png").convert("L"))  # noqa: E731
    return clean, cams, out, read


def test_the_benchs_border_is_erased_from_both_drawings_and_nothing_else(tmp_path):
    clean, cams, out, read = _render(tmp_path, "bench", _scene(tilt_deg=20.0),
                                     ("freestyle", "freestyle_visible", "depth"), RenderSettings(res=96))
    before = {k: [read(k, i) for i in range(2)] for k in ("freestyle", "freestyle_visible")}
    meta = json.loads((clean / "mesh_meta.json").read_text())
    with np.load(clean / "render_mesh.npz") as d:
        seg = ground_borders(d["vertices"], d["faces"], ground_height(meta))
    assert len(seg) == 4 * N
    done = erase_ground_borders(out, clean, cams, 1.3 * 96 / 224)
    assert done["edges"] == 4 * N and done["pixels_erased"] > 0
    for i, cam in enumerate(cams):
        seen, every = border_masks(seg, cam, np.load(out / "depth" / f"{i:04d}.npy"), 1.3 * 96 / 224)
        vis, hid = read("freestyle_visible", i), read("freestyle", i)
        b_vis, b_hid = before["freestyle_visible"][i], before["freestyle"][i]
        assert (b_vis[seen] < 255).mean() > 0.3                   # the border was drawn ...
        assert (vis[seen] == 255).all()                           # ... and is gone
        assert np.array_equal(vis[~seen], b_vis[~seen])           # nothing else touched
        assert (hid[every] >= vis[every]).all() and (hid[every] <= np.maximum(b_hid[every], vis[every])).all()
        assert np.array_equal(hid[~every], b_hid[~every])
        assert (vis < 128).sum() > 0.2 * (b_vis < 128).sum()      # the box and the tube are still drawn
    flat = tmp_path / "flat"
    write_clean_mesh(clean_mesh(tmp_path / "bench.obj", remove_interior=False, ground_share=0.0), flat)
    assert erase_ground_borders(out, flat, cams, 1.0) is None   # no ground: the drawings are left as they are


def test_chains_shorter_than_min_line_px_are_not_drawn(tmp_path):
    big = trimesh.creation.box(extents=(1.0, 0.8, 0.8))
    dot = trimesh.creation.box(extents=(0.03, 0.03, 0.03))   # a few pixels across at 96^2: a crease speck
    dot.apply_translation((0.0, 0.9, 0.0))
    scene = trimesh.util.concatenate([big, dot])
    cams, draws = None, {}
    for m in (0.0, 8.0):
        _, cams, _, read = _render(tmp_path, f"m{m:g}", scene, ("freestyle_visible",),
                                   RenderSettings(res=96, min_line_px=m))
        draws[m] = [read("freestyle_visible", i) < 255 for i in range(2)]
    with np.load(tmp_path / "clean-m0" / "render_mesh.npz") as d:
        V = d["vertices"]
    top = V[:, 1] > V[:, 1].max() - 0.05 * np.ptp(V[:, 1])       # the dot's corners
    uv = project(torch.as_tensor(V[top]), cams)[0].numpy()
    for i in range(2):
        c0, r0 = np.floor(uv[i].min(axis=0)).astype(int) - 2
        c1, r1 = np.ceil(uv[i].max(axis=0)).astype(int) + 2
        near = np.zeros((96, 96), bool)
        near[r0:r1, c0:c1] = True
        assert draws[0.0][i][near].sum() > 4 and not draws[8.0][i][near].any()     # the speck is gone
        assert draws[8.0][i][~near].sum() > 0.9 * draws[0.0][i][~near].sum()       # the box's edges stay
    with pytest.raises(ValueError, match="min_line_px"):
        render_views(tmp_path / "clean-m0" / "render_mesh.npz", cams, tmp_path / "bad",
                     settings=RenderSettings(res=96, min_line_px=-1.0), kinds=("freestyle",))


def test_the_speck_probe_leaves_out_a_noisy_surfaces_specks_and_keeps_a_clean_shapes_lines(tmp_path):
    """A bench whose vertices the scanner's noise moves (crease specks everywhere) against a clean box."""
    from pipeline.config.presets import load_config
    from pipeline.stages.render import SPECKS_MAX, speck_probe

    cfg = load_config("cpu")
    cams = [make_camera(e, a, res=224) for e in (15.0, 30.0) for a in (20.0, 110.0, 200.0, 290.0)]
    V, F = _bench(60)
    noisy = V.copy()
    noisy[:, 1] += np.random.default_rng(0).normal(0.0, 0.006, len(V))
    shares = {}
    for name, mesh in (("noisy", trimesh.Trimesh(noisy, F, process=False)),
                       ("box", trimesh.creation.box(extents=(1.0, 0.8, 0.8)))):
        clean = tmp_path / f"clean-{name}"
        mesh.export(tmp_path / f"{name}.obj")
        write_clean_mesh(clean_mesh(tmp_path / f"{name}.obj", remove_interior=False, ground_share=0.0), clean)
        shares[name] = speck_probe(clean, cams, cfg, tmp_path / f"probe-{name}", threads=1)
        assert not (tmp_path / f"probe-{name}").exists()         # the scratch renders are gone
    assert shares["noisy"]["left_out"] and shares["noisy"]["share"] > SPECKS_MAX
    assert not shares["box"]["left_out"] and shares["box"]["share"] < 0.05
