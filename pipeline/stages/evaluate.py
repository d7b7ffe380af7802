"""Evaluate: the metrics of ``shared/notes/metrics.md`` plus the turntable; writes ``metrics.json`` and
``turntable.gif``."""

from __future__ import annotations

import numpy as np

from ..config.schema import Config
from ..io.atomic import atomic_write_json
from .clean import load_clean_mesh
from .optimize import read_stage_output
from .polish import final_curves_stage
from .registry import Stage, StageContext, Timings

__all__ = ["STAGE"]


def _inputs(cfg: Config) -> tuple[str, ...]:
    return ("clean", final_curves_stage(cfg), "render_turntable") + (("render_novel",) if cfg.eval.novel_views else ())


def line_metrics(cfg: Config, scene, curves, novel, ink) -> dict:
    """Line precision / recall / F (hidden-line, visible and detail targets) and the tangle statistics of
    metrics.md on the novel views; ``ink`` (V, 1, R, R) is the curve render of those views, ``scene`` the
    cleaned mesh's :func:`pipeline.geometry.distance.raycasting_scene` (for the visible lines)."""
    from ..evaluate.lines import line_scores, render_visible_curves, tangle_stats
    from ..geometry.cameras import project
    from ..geometry.curves import evaluate
    from ..raster import recommended_samples
    from ..render.targets import canny_ink

    out: dict = {}
    curve_inks = list(ink[:, 0].numpy())
    out.update(line_scores(curve_inks, list(novel.freestyle[:, 0].numpy())))
    if novel.freestyle_visible is not None:
        pts = evaluate(curves.float(), recommended_samples(novel.res))
        vis = render_visible_curves(pts, novel.cameras, scene, cfg.render.line_width_at_512)
        out.update(line_scores(list(vis[:, 0].numpy()), list(novel.freestyle_visible[:, 0].numpy()),
                               suffix="_visible"))
    if novel.surface is not None:
        r = cfg.render
        edges = canny_ink(novel.surface, sigma=r.canny_sigma, low=r.canny_low, high=r.canny_high)
        detail = np.maximum(novel.freestyle[:, 0].numpy(), edges[:, 0].numpy())
        out.update(line_scores(curve_inks, list(detail), suffix="_detail"))
    uv, _ = project(evaluate(curves.double(), 64), novel.cameras)
    out.update(tangle_stats(uv.numpy()))
    return out


def run(ctx: StageContext) -> dict:
    from ..evaluate.chamfer import mean_line_chamfer
    from ..evaluate.geometry import coverage, precision
    from ..evaluate.perceptual import perceptual_metrics, resize224
    from ..export.turntable import write_turntable
    from ..geometry.distance import raycasting_scene
    from ..render.curves import render_curves
    from ..render.targets import load_render_set

    cfg = ctx.cfg
    t = Timings()
    V, F, _ = load_clean_mesh(ctx.inputs["clean"])
    curves, stages = read_stage_output(ctx.inputs[final_curves_stage(cfg)])
    m: dict = {"n_curves": int(len(curves)),
               "n_curves_stage1": int(sum(1 for s in stages if s == 1)),
               "n_curves_stage2": int(sum(1 for s in stages if s == 2))}
    cnp = curves.double().numpy()
    m["coverage"] = m["coverage_rms"] = m["precision"] = None
    if len(curves):
        with t("geometry"):
            cov = coverage(V, F, cnp, n_surface=cfg.eval.n_surface, n_per_curve=cfg.eval.n_per_curve, seed=0)
            m.update({"coverage": float(cov), "coverage_rms": float(np.sqrt(cov)), "precision": float(precision(V, F, cnp))})
    m["line_chamfer"] = m["lpips"] = m["clip_img"] = None
    m["hidden_lines"] = cfg.render.hidden_lines
    m["perceptual_note"] = "no novel-view surface renders"
    width = cfg.render.line_width_at_512
    scene = raycasting_scene(V, F)  # the visible-line metrics' and the turntable's ray casts
    if "render_novel" in ctx.inputs and len(curves):
        with t("lines"):
            novel = load_render_set(ctx.inputs["render_novel"])
            ink = render_curves(curves, novel.cameras, width_at_512=width)
            m["line_chamfer"] = float(mean_line_chamfer(list(ink[:, 0].numpy()), list(novel.freestyle[:, 0].numpy())))
            m["line_chamfer_views"] = len(novel.cameras)
            m["line_chamfer_res"] = novel.res
            m.update(line_metrics(cfg, scene, curves, novel, ink))
        if novel.surface is not None:  # perceptual metrics are defined at 224^2
            with t("perceptual"):
                ink224 = render_curves(curves, [c.with_res(224) for c in novel.cameras], width_at_512=width)
                m.update(perceptual_metrics(ink224, resize224(novel.surface), weights_dir=cfg.run.weights_dir or None))
    with t("turntable"):
        write_turntable(ctx.out / "turntable.gif", curves, load_render_set(ctx.inputs["render_turntable"]), scene,
                        width_at_512=width, hidden=cfg.eval.turntable_hidden)
    atomic_write_json(ctx.out / "metrics.json", m)
    return {"n_curves": m["n_curves"], "timings": t}


STAGE = Stage(name="eval", task="Evaluate", title="evaluate", inputs=_inputs,
              claims=("eval.*", "render.line_width_at_512", "render.hidden_lines", "run.weights_dir",
                      "render.canny_sigma", "render.canny_low", "render.canny_high"),
              externals=(), version=4, run=run)
