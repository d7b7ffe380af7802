"""Evaluate: the metrics of ``shared/notes/metrics.md`` plus the turntable; writes ``metrics.json`` and
``turntable.gif``."""

from __future__ import annotations

import numpy as np

from ..config.schema import Config
from ..io.atomic import atomic_write_json
from .clean import load_clean_mesh
from .optimize import read_stage_output
from .strokes import final_curves_stage, read_colour_edges
from .registry import Stage, StageContext, Timings

__all__ = ["STAGE"]


def _inputs(cfg: Config) -> tuple[str, ...]:
    return ("clean", final_curves_stage(cfg), "render_turntable") + (("render_novel",) if cfg.eval.novel_views else ())


def texture_line_metrics(novel, visible_inks: list, textured: bool, lines=None) -> dict:
    """``line_*_texture`` and ``line_*_all`` of metrics.md ("Texture") from the curves' visible ink (V of (R, R)):
    against the texture lines of the novel views' albedo renders (inside their surface masks; ``lines`` (V, R, R)
    bool where the render stage found them already); without an appearance the ``_texture`` values are null and
    ``_all`` is ``_visible`` (no texture lines)."""
    from ..evaluate.lines import line_scores
    from ..evaluate.texture import NO_APPEARANCE, texture_line_scores
    from ..render.targets import texture_lines

    fv = list(novel.freestyle_visible[:, 0].numpy())
    if textured and novel.albedo is not None and novel.albedo_mask is not None:
        if lines is None:
            lines = texture_lines(novel.albedo.permute(0, 2, 3, 1).numpy(), novel.albedo_mask.numpy())
        out = texture_line_scores(visible_inks, lines, fv)
        if out["line_recall_texture"] is None:
            out["texture_lines_note"] = "no texture line in any novel view (one uniform colour?)"
        return out
    vis = line_scores(visible_inks, fv, taus=(4.0,), suffix="_all")
    note = NO_APPEARANCE if not textured else "the novel views have no albedo renders"
    return {"line_precision_texture": None, "line_recall_texture": None, **vis, "texture_lines_note": note}


def texture_recall_metrics(clean_dir, curves, points=None) -> dict:
    """``texture_recall`` of metrics.md (on the surface, independent of renders), the number of texture edge
    points it counts, and ``texture_note`` where it is null; ``points``: those points where the final strokes
    found them already (:func:`pipeline.stages.strokes.read_colour_edges`, the same function of the same mesh)."""
    from ..evaluate.texture import NO_APPEARANCE, texture_edge_points, texture_recall
    from .clean import clean_appearance
    from .render import has_appearance

    if not has_appearance(clean_dir):
        return {"texture_recall": None, "texture_note": NO_APPEARANCE}
    if points is not None:
        pts = np.asarray(points, np.float64)
    else:
        V, F, uv, image, colors = clean_appearance(clean_dir)
        pts = texture_edge_points(V, F, uv, image, colors)
    out = {"texture_recall": texture_recall(pts, curves.double()), "texture_edge_points": int(len(pts))}
    if out["texture_recall"] is None:
        out["texture_note"] = "no colour edge found on the surface (one uniform colour)"
    return out


def line_metrics(cfg: Config, scene, curves, novel, ink, textured: bool = False, texture=None) -> dict:
    """Line precision / recall / F (hidden-line, visible, detail, texture and visible + texture targets) and the
    tangle statistics of metrics.md on the novel views; ``ink`` (V, 1, R, R) is the curve render of those views,
    ``scene`` the cleaned mesh's :func:`pipeline.geometry.distance.raycasting_scene` (for the visible lines),
    ``textured``: the mesh has an appearance (the texture lines; ``texture`` (V, R, R) bool: those lines, found
    by the render stage)."""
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
        vis = list(render_visible_curves(pts, novel.cameras, scene, cfg.render.line_width_at_512)[:, 0].numpy())
        out.update(line_scores(vis, list(novel.freestyle_visible[:, 0].numpy()), suffix="_visible"))
        out.update(texture_line_metrics(novel, vis, textured, texture))
    if novel.surface is not None:
        r = cfg.render
        edges = canny_ink(novel.surface, sigma=r.canny_sigma, low=r.canny_low, high=r.canny_high)
        detail = np.maximum(novel.freestyle[:, 0].numpy(), edges[:, 0].numpy())
        out.update(line_scores(curve_inks, list(detail), suffix="_detail"))
    uv, _ = project(evaluate(curves.double(), 64), novel.cameras)
    out.update(tangle_stats(uv.numpy()))
    return out


def stroke_value(curves, novel, texture, width: float) -> dict:
    """metrics.md "Stroke value" on the novel views: the targets are the Freestyle lines (hidden lines as in line
    P/R) united with the texture lines (``texture`` (V, R, R) bool, where the mesh has an appearance)."""
    from ..evaluate.strokes import stroke_value_metrics

    lines = novel.freestyle[:, 0].numpy() > 0.5
    if texture is not None:
        lines = lines | np.asarray(texture, bool)
    return stroke_value_metrics(curves, novel.cameras, lines, width_at_512=width)


def run(ctx: StageContext) -> dict:
    from ..evaluate.chamfer import mean_line_chamfer
    from ..evaluate.geometry import coverage, precision
    from ..evaluate.perceptual import perceptual_metrics, resize224
    from ..export.turntable import write_turntable
    from ..geometry.distance import raycasting_scene
    from ..render.curves import render_curves
    from ..render.targets import load_metric_texture_lines, load_render_set
    from .render import has_appearance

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
    m.update(idle_strokes=None, stroke_gain_min=None, stroke_gain_median=None)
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
            texture = load_metric_texture_lines(ctx.inputs["render_novel"])
            m.update(line_metrics(cfg, scene, curves, novel, ink, has_appearance(ctx.inputs["clean"]), texture))
        with t("stroke_value"):
            m.update(stroke_value(curves, novel, texture, width))
        if novel.surface is not None:  # perceptual metrics are defined at 224^2
            with t("perceptual"):
                ink224 = render_curves(curves, [c.with_res(224) for c in novel.cameras], width_at_512=width)
                m.update(perceptual_metrics(ink224, resize224(novel.surface), weights_dir=cfg.run.weights_dir or None))
    with t("texture"):
        m.update(texture_recall_metrics(ctx.inputs["clean"], curves,
                                        read_colour_edges(ctx.inputs[final_curves_stage(cfg)])))
    with t("turntable"):
        write_turntable(ctx.out / "turntable.gif", curves, load_render_set(ctx.inputs["render_turntable"]), scene,
                        width_at_512=width, hidden=cfg.eval.turntable_hidden)
    atomic_write_json(ctx.out / "metrics.json", m)
    return {"n_curves": m["n_curves"], "timings": t}


STAGE = Stage(name="eval", task="Evaluate", title="evaluate", inputs=_inputs,
              claims=("eval.*", "render.line_width_at_512", "render.hidden_lines", "run.weights_dir",
                      "render.canny_sigma", "render.canny_low", "render.canny_high"),
              externals=(), version=7, run=run)
