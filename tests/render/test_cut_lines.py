"""The line drawings leave out the borders that CleanMesh's interior removal opened (pipeline/stages/render.py)."""

from __future__ import annotations

import numpy as np
from PIL import Image

from pipeline.geometry.cameras import make_camera
from pipeline.mesh.clean import clean_mesh, write_clean_mesh
from pipeline.mesh.procedural import write_obj
from pipeline.render import RenderSettings, render_views
from pipeline.stages.render import erase_cut_lines, has_cut_edges
from procedural_parts import chair


def test_the_opened_leg_rims_are_drawn_alone_and_erased_from_the_hidden_lines(tmp_path):
    V, F, _ = chair()
    clean = tmp_path / "clean"
    write_clean_mesh(clean_mesh(write_obj(tmp_path / "chair.obj", V, [(None, F, None)])), clean)
    assert has_cut_edges(clean)
    cams = [make_camera(20.0, a, res=128) for a in (30.0, 120.0)]
    out = tmp_path / "r"
    render_views(clean / "render_mesh.npz", cams, out, settings=RenderSettings(res=128),
                 kinds=("freestyle", "freestyle_cut"), threads=1)
    read = lambda kind, i: np.asarray(Image.open(out / kind / f"{i:04d}.png").convert("L"))  # noqa: E731
    before = [read("freestyle", i) for i in range(2)]
    cut = [read("freestyle_cut", i) < 255 for i in range(2)]
    for b, c in zip(before, cut):
        assert 20 < c.sum() < 0.3 * (b < 255).sum()       # the rims alone: a small part of the drawing
        assert (b[c] < 255).mean() > 0.9                  # ... which the hidden-line drawing holds
    erased = erase_cut_lines(out)
    assert erased > 0
    for i, (b, c) in enumerate(zip(before, cut)):
        after = read("freestyle", i)
        assert (after[c] == 255).all() and (after < 255).sum() > 0.5 * (b < 255).sum()
        assert np.array_equal(after[~c & (b == 255)], b[~c & (b == 255)])   # nothing drawn anew


def test_without_opened_edges_nothing_is_marked(tmp_path):
    V, F, _ = chair()
    clean = tmp_path / "clean"
    write_clean_mesh(clean_mesh(write_obj(tmp_path / "chair.obj", V, [(None, F, None)]), remove_interior=False),
                     clean)
    assert not has_cut_edges(clean)


def test_an_opened_edge_the_view_sees_stays_in_the_hidden_line_drawing(tmp_path):
    """Seen from below, the leg rims are the legs' junctions with the seat, lines a viewer sees: the visible-line
    drawing inks them, and the hidden-line drawing keeps them (it holds every visible line); from above they are
    hidden behind the seat and erased."""
    V, F, _ = chair()
    clean = tmp_path / "clean"
    write_clean_mesh(clean_mesh(write_obj(tmp_path / "chair.obj", V, [(None, F, None)])), clean)
    cams = [make_camera(-25.0, 30.0, res=128), make_camera(25.0, 30.0, res=128)]
    out = tmp_path / "r"
    render_views(clean / "render_mesh.npz", cams, out, settings=RenderSettings(res=128),
                 kinds=("freestyle", "freestyle_visible", "freestyle_cut"), threads=1)
    read = lambda kind, i: np.asarray(Image.open(out / kind / f"{i:04d}.png").convert("L"))  # noqa: E731
    cut = [read("freestyle_cut", i) < 255 for i in range(2)]
    seen = [read("freestyle_visible", i) < 255 for i in range(2)]
    share_seen = [(c & s).sum() / c.sum() for c, s in zip(cut, seen)]
    assert share_seen[0] > 0.3 and share_seen[1] < 0.6 * share_seen[0]   # seen from below, behind the seat above
    erase_cut_lines(out)
    below, above = read("freestyle", 0), read("freestyle", 1)
    assert (below[cut[0] & seen[0]] < 255).mean() > 0.95          # the junctions seen from below stay
    assert (above[cut[1] & ~seen[1]] == 255).all()                # the hidden rims are erased
    assert (below[cut[0] & ~seen[0]] == 255).all()
    for i, drawing in enumerate((below, above)):                  # every visible line is in the hidden drawing
        assert (drawing[seen[i]] < 255).mean() > 0.97
