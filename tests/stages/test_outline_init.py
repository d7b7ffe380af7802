"""Outline starts of a stage (pipeline.evidence.outlines.outline_curves) on an analytic sphere with a painted
equator (no Blender): curves lie on the lifted lines, and weighting by line support across views puts the line
every view draws (the equator) before a silhouette that only its own view draws."""

from __future__ import annotations

import numpy as np
import torch

from pipeline.geometry.curves import evaluate
from pipeline.render.targets import RenderSet
from pipeline.evidence.outlines import outline_curves
from tests.evidence.test_evidence_stability import make_scene


def _renders():
    cams, depth, sil, eq = make_scene()
    lines = torch.from_numpy(np.maximum(sil, eq).astype(np.float32))
    return RenderSet(cameras=cams, freestyle=lines, surface=None, depth=torch.from_numpy(depth),
                     freestyle_visible=lines)


def _height(curves):
    return evaluate(curves.double(), 32)[..., 1].abs().amax(dim=1)       # (n,) largest |y| along each curve


def test_outlines_lie_on_the_lifted_lines_and_support_prefers_the_equator():
    r = _renders()
    plain = outline_curves(r, 6, 4, seed=0, existing=None)
    assert len(plain) == 6
    radius = evaluate(plain.double(), 32).norm(dim=-1)
    assert float((radius - 0.8).abs().max()) < 0.06                    # on the sphere
    supported = outline_curves(r, 2, 4, seed=0, existing=None, support_power=4.0)
    assert float(_height(supported).max()) < 0.08                     # both on the equator (y = 0)
    assert float(_height(plain).max()) > 0.3                          # longest first also takes silhouettes


def test_coverage_selection_of_outlines_avoids_drawn_lines():
    r = _renders()
    first = outline_curves(r, 1, 4, seed=0, existing=None, support_power=4.0)
    rng = np.random.default_rng(0)
    surf = rng.normal(size=(3000, 3))
    surf = 0.8 * surf / np.linalg.norm(surf, axis=1, keepdims=True)
    nxt = outline_curves(r, 1, 4, seed=0, existing=first, surface=surf, support_power=4.0)
    a, b = evaluate(first.double(), 32)[0], evaluate(nxt.double(), 32)[0]
    assert float(torch.cdist(b, a).min(dim=1).values.mean()) > 0.1        # not the same line again


def test_looser_chain_fits_give_longer_outlines_still_on_the_sphere():
    """The lifted silhouettes are cut into short pieces by the 3D turn test and the 0.02 fit tolerance; with
    no turn cuts, smoothing along the chain and a 0.03 tolerance the outlines come out much longer."""
    from pipeline.geometry.curves import lengths

    r = _renders()
    short = outline_curves(r, 40, 4, seed=0, existing=None)
    long = outline_curves(r, 40, 4, seed=0, existing=None, max_turn_deg=180.0, smooth=5, fit_tol=0.03)
    assert float(lengths(long.double(), 64).mean()) > 1.4 * float(lengths(short.double(), 64).mean())
    radius = evaluate(long.double(), 64).norm(dim=-1)
    assert float((radius - 0.8).abs().max()) < 0.06


def test_min_length_keeps_short_pieces_from_starting_curves():
    """Outline pieces shorter than ``min_length`` start no curve (no dashes); the longer ones are the same."""
    from pipeline.geometry.curves import lengths

    r = _renders()
    every = outline_curves(r, 40, 4, seed=0, existing=None)
    lens = lengths(every.double(), 64)
    cut = float(torch.quantile(lens, 0.5))
    assert float(lens.min()) < cut                                   # some pieces are short
    kept = outline_curves(r, 40, 4, seed=0, existing=None, min_length=cut)
    assert 0 < len(kept) < len(every)
    assert float(lengths(kept.double(), 64).min()) >= cut - 1e-6
    # the kept ones are the long pieces of the unrestricted run
    d = torch.cdist(kept.reshape(len(kept), -1), every.reshape(len(every), -1)).min(dim=1).values
    assert float(d.max()) < 1e-5


def test_stage2_starts_on_the_evidence_its_targets_draw():
    """With Freestyle targets alone, stage II starts on geometry evidence only (a curve started on a texture edge
    that its loss does not see shrinks to a dash); with the Canny edges among its targets, on texture too."""
    from pipeline.config import load_config
    from pipeline.stages.optimize import initial_curves
    from tests.evidence.test_evidence_chains import segment

    rng = np.random.default_rng(1)
    geo = segment([-0.6, -0.3, 0.0], [0.2, -0.3, 0.0], 120, rng, 0.002)
    tex = segment([-0.4, 0.4, 0.3], [0.3, 0.4, 0.3], 120, rng, 0.002)
    ev = {"points": np.concatenate([geo, tex]).astype(np.float32), "stability": np.full(240, 0.9, np.float32),
          "kind": np.repeat(np.array([0, 1], np.int8), 120), "normals": np.zeros((240, 3), np.float32)}
    surf = rng.uniform(-0.7, 0.7, (500, 3))

    def start(canny: bool) -> torch.Tensor:
        over = {"run.n_curves": 4, "stage2.outline_share": 0.0, "stage2.init_select": "score",
                "stage2.canny_targets": canny}
        cfg = load_config("cpu", over)
        curves, info = initial_curves(2, cfg.stage2, cfg, surf, None, ev, renders=None)
        return evaluate(curves[: info["evidence"]].double(), 32)

    on_geo = start(False)
    assert len(on_geo) == 1 and float((on_geo[..., 1] + 0.3).abs().max()) < 0.02      # the geometry line only
    both = start(True)
    assert len(both) == 2 and sorted(round(float(y), 1) for y in both[..., 1].mean(dim=1)) == [-0.3, 0.4]


def _sphere_case():
    """The analytic scene's cameras, renders and evidence, its sphere as a mesh (V, F) and six arcs of the
    latitude at 50 degrees north (6, 4, 3): on the sphere, on no line of any view."""
    import trimesh

    from pipeline.evidence.stability import evidence_from_arrays

    cams, depth, sil, eq = make_scene()
    ev = evidence_from_arrays(np.maximum(sil, eq), depth, cams)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.8)
    y, rho = 0.8 * np.sin(np.radians(50)), 0.8 * np.cos(np.radians(50))
    a = np.radians(60) * np.arange(6)[:, None] + np.linspace(0, np.radians(50), 4)
    arcs = torch.tensor(np.stack([rho * np.cos(a), np.full(a.shape, y), rho * np.sin(a)], -1), dtype=torch.float32)
    return cams, _renders(), ev, np.asarray(sphere.vertices), np.asarray(sphere.faces), arcs


def test_final_swaps_trade_off_line_curves_for_the_lines_and_take_no_dashes():
    """select_final on the analytic sphere: curves along a latitude (on no line of any view) swap places
    with the pool's lifted equator and silhouettes; a candidate shorter than the length prior's minimum
    never joins."""
    from pipeline.config import load_config
    from pipeline.geometry.curves import lengths
    from pipeline.stages.select import raw_candidates, select_final

    cams, r, ev, V, F, curves = _sphere_case()
    cfg = load_config("cpu", {"views.n_azim": 8, "stage2.select_swaps": 20, "stage2.select_chords": False,
                              "stage2.min_length": 0.5, "stage2.init_min_length": 0.05})
    raw = raw_candidates(cfg, 2, r, ev)
    assert any(len(v) and float(lengths(v.double(), 32).min()) < 0.5 for v in raw.values())   # dashes on offer
    out, stages, rec = select_final(curves, [2] * 6, 2, cfg, r, ev, V, F)
    assert len(out) == 6 and stages == [2] * 6 and rec["swaps"]
    assert rec["final"]["f"] > rec["optimised"]["f"] and rec["final"]["precision"] >= rec["optimised"]["precision"]
    assert rec["final"]["coverage"] <= max(cfg.stage2.coverage_target, rec["optimised"]["coverage"])
    new = [c for c in out if not any(torch.equal(c, a) for a in curves)]
    assert new and float(lengths(torch.stack(new).double(), 32).min()) >= 0.5
    # without the length prior the short candidates may join
    cfg0 = load_config("cpu", {"views.n_azim": 8, "stage2.select_swaps": 20, "stage2.select_chords": False,
                               "stage2.w_length": 0.0, "stage2.min_length": 0.5})
    assert select_final(curves, [2] * 6, 2, cfg0, r, ev, V, F)[2]["allowed"] > rec["allowed"]


def test_final_choice_takes_the_mesh_contour_generators_of_the_training_eyes():
    """With select_mesh_contours the pool holds pieces of the sphere's exact contour circles for the training
    eyes (p . e = r^2 on |p| = r); on the analytic sphere, whose line renders are those silhouettes, swaps
    take some of them, and each lies on one eye's circle."""
    from pipeline.config import load_config
    from pipeline.stages.select import select_final

    cams, r, ev, V, F, curves = _sphere_case()
    over = {"views.n_azim": 8, "stage2.select_swaps": 20, "stage2.select_chords": False}
    rec0 = select_final(curves, [2] * 6, 2, load_config("cpu", {**over, "stage2.select_mesh_contours": False}),
                        r, ev, V, F)[2]
    out, _, rec = select_final(curves, [2] * 6, 2, load_config("cpu", {**over, "stage2.select_mesh_contours": True}),
                               r, ev, V, F)
    assert "mesh" not in rec0["sources"] and rec["pool"] > rec0["pool"]
    assert rec["sources"]["mesh"] >= 1 and rec["final"]["f"] > rec["optimised"]["f"]
    mesh_in = [sw["in"] for sw in rec["swaps"] if sw["in_source"] == "mesh"]
    assert mesh_in
    eyes = np.stack([c.eye for c in cams])
    for c in out:
        s = evaluate(c[None].double(), 32)[0].numpy()
        if not any(np.abs(s @ e / np.linalg.norm(e) - 0.64 / np.linalg.norm(e)).max() < 0.03 for e in eyes):
            continue
        assert np.abs(np.linalg.norm(s, axis=1) - 0.8).max() < 0.02
        break
    else:
        raise AssertionError("no chosen curve lies on a training eye's contour circle")


def test_the_candidate_pool_stage_gives_the_same_choice(tmp_path):
    """The pool made beforehand by the CandidatePool stage (outlines, evidence chains, mesh contours, their
    tangle and ink table, written to pool.npz) and the chords made by the choice itself give the same choice as
    the pool made in one piece."""
    from pipeline.config import load_config
    from pipeline.stages.pool import POOL_FILE, pool_arrays, pool_distances, read_pool
    from pipeline.stages.select import raw_candidates, select_final

    cams, r, ev, V, F, curves = _sphere_case()
    cfg = load_config("cpu", {"views.n_azim": 8, "stage2.select_swaps": 20, "stage2.select_chords": True})
    raw = raw_candidates(cfg, 2, r, ev, mesh=(V, F))
    arrays = pool_arrays(cfg, r, raw)
    rows, d2 = pool_distances(cfg, (V, F), raw, arrays)
    assert 0 < len(d2) < len(rows) and (rows >= 0).sum() == len(d2)  # only the candidates the choice may take
    np.savez(tmp_path / POOL_FILE, **arrays, d2_rows=rows, d2=d2)
    pool = read_pool(tmp_path)
    assert list(pool[0]) == ["outline", "evidence", "mesh"] and pool[2].n == sum(len(v) for v in raw.values())
    whole = select_final(curves, [2] * 6, 2, cfg, r, ev, V, F)
    made = select_final(curves, [2] * 6, 2, cfg, r, None, V, F, pool=pool)
    assert torch.equal(whole[0], made[0]) and whole[1] == made[1]
    assert whole[2]["swaps"] == made[2]["swaps"] and whole[2]["sources"] == made[2]["sources"]
    assert "cover" in made[2]["sources"]
