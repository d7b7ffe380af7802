"""The final polish (pipeline/optimize/polish.py) on a cube whose 12 edges are the training views' lines."""

import numpy as np
import pytest
import torch
import trimesh

from pipeline.config.schema import StageConfig
from pipeline.geometry.cameras import make_camera
from pipeline.geometry.curves import evaluate
from pipeline.optimize.polish import polish, polish_targets
from pipeline.raster import stroke_width_px
from pipeline.render.curves import render_curves
from pipeline.render.targets import RenderSet

RES, WIDTH_AT_512 = 96, 8.0
H = 0.45  # half the cube's side


def _edges() -> torch.Tensor:
    """(12, 4, 3) the cube's edges as straight Béziers with evenly spaced control points."""
    corners = np.array([[x, y, z] for x in (-H, H) for y in (-H, H) for z in (-H, H)])
    pairs = [(i, j) for i in range(8) for j in range(i + 1, 8) if np.sum(corners[i] != corners[j]) == 1]
    t = np.linspace(0, 1, 4)[None, :, None]
    return torch.tensor(np.stack([corners[i] + t[0] * (corners[j] - corners[i]) for i, j in pairs]),
                        dtype=torch.float32)


def _setup():
    box = trimesh.creation.box(extents=(2 * H, 2 * H, 2 * H))
    V, F = np.asarray(box.vertices), np.asarray(box.faces)
    cams = [make_camera(e, a, res=RES) for e in (20.0, 35.0) for a in range(15, 360, 45)]
    edges = _edges()
    ink = render_curves(edges, cams, width_at_512=WIDTH_AT_512)
    renders = RenderSet(cameras=cams, freestyle=ink, surface=None, depth=None, freestyle_visible=None)
    tg = polish_targets(renders, V, F, width=stroke_width_px(RES, WIDTH_AT_512), seed=0)
    st = StageConfig(polish_steps=60, polish_every=20, polish_lam=0.0, polish_tol_px=3.0, polish_recall=0.5,
                     w_fold=1.0, coverage_floor_px=2.0, coverage_target=0.05)
    return edges, tg, st


def _off_edges(edges: torch.Tensor) -> torch.Tensor:
    """Each edge moved 0.06 (about 2.5 px) along one of its two faces, towards the face's centre: still on the
    cube, off its lines."""
    out = edges.clone()
    for k, e in enumerate(edges):
        mid = e.mean(0)
        axis = int(np.argmax(np.abs(mid.numpy()) * (np.abs(mid.numpy()) > H / 2)))  # one of the two faces' axes
        other = [a for a in range(3) if abs(float(mid[a])) > H / 2 and a != axis][0]
        out[k, :, other] -= 0.06 * np.sign(float(mid[other]))
    return out


def _dist_to_edges(curves: torch.Tensor, edges: torch.Tensor) -> float:
    p = evaluate(curves.double(), 32).reshape(-1, 3)
    q = evaluate(edges.double(), 400).reshape(-1, 3)
    return float(torch.cdist(p, q).amin(1).mean())


def test_polish_moves_strokes_back_onto_the_lines_and_never_scores_worse():
    edges, tg, st = _setup()
    start = _off_edges(edges)
    out, rec = polish(start, tg, st, seed=0)
    assert out.shape == start.shape
    before, after = _dist_to_edges(start, edges), _dist_to_edges(out, edges)
    assert before > 0.04 and after < 0.5 * before, (before, after)
    assert rec["kept_step"] > 0 and rec["after"]["f"] > rec["before"]["f"]
    assert rec["after"]["precision"] >= rec["floor"]
    assert len(rec["checks"]) == 3


def test_polish_keeps_its_input_when_nothing_scores_better_and_is_deterministic():
    edges, tg, st = _setup()
    out, rec = polish(edges, tg, st, seed=0)            # already on the lines: nothing to gain
    again, _ = polish(edges, tg, st, seed=0)
    assert torch.equal(out, again)
    assert rec["after"]["f"] >= rec["before"]["f"]
    if rec["kept_step"] == 0:
        assert torch.equal(out, edges)
    assert _dist_to_edges(out, edges) < 0.01


def test_polish_keeps_no_set_that_covers_worse_than_its_start():
    """With coverage pursued down to 0 (coverage_target 0), the sets on the edges, which cover the cube worse
    than the start's inward strokes, are not kept: the polish returns its input."""
    edges, tg, st = _setup()
    st.coverage_target = 0.0
    start = _off_edges(edges)
    out, rec = polish(start, tg, st, seed=0)
    assert any(c["coverage"] > rec["before"]["coverage"] for c in rec["checks"])
    kept = [c for c in rec["checks"] if c["step"] == rec["kept_step"]]
    assert rec["kept_step"] == 0 or kept[0]["coverage"] <= rec["before"]["coverage"]
    if rec["kept_step"] == 0:
        assert torch.equal(out, start.float())


@pytest.mark.parametrize("key,value", [("stage2.polish_steps", -1), ("stage2.polish_visible", 1.5),
                                       ("stage2.polish_tol_px", 0.0), ("stage2.polish_every", 0)])
def test_bad_polish_settings_are_config_errors(key, value):
    from pipeline.config import load_config
    from pipeline.errors import UserError

    with pytest.raises(UserError, match=key.split(".")[1]):
        load_config("cpu", overrides={key: value})
