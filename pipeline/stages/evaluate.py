"""Evaluate: the metrics of ``shared/notes/metrics.md`` plus the turntable; writes ``metrics.json`` and
``turntable.gif``."""

from __future__ import annotations

import numpy as np

from ..config.schema import Config
from ..io.atomic import atomic_write_json
from .clean import load_clean_mesh
from .optimize import read_stage_output
from .registry import Stage, StageContext

__all__ = ["STAGE"]


def _inputs(cfg: Config) -> tuple[str, ...]:
    return ("clean", "stage2", "render_turntable") + (("render_novel",) if cfg.eval.novel_views else ())


def run(ctx: StageContext) -> dict:
    from ..evaluate.chamfer import mean_line_chamfer
    from ..evaluate.geometry import coverage, precision
    from ..evaluate.perceptual import perceptual_metrics, resize224
    from ..export.turntable import write_turntable_gif
    from ..render.curves import render_curves
    from ..render.targets import load_render_set

    cfg = ctx.cfg
    V, F, _ = load_clean_mesh(ctx.inputs["clean"])
    curves, stages = read_stage_output(ctx.inputs["stage2"])
    m: dict = {"n_curves": int(len(curves)),
               "n_curves_stage1": int(sum(1 for s in stages if s == 1)),
               "n_curves_stage2": int(sum(1 for s in stages if s == 2))}
    cnp = curves.double().numpy()
    if len(curves):
        cov = coverage(V, F, cnp, n_surface=cfg.eval.n_surface, n_per_curve=cfg.eval.n_per_curve, seed=0)
        m["coverage"] = float(cov)
        m["coverage_rms"] = float(np.sqrt(cov))
        m["precision"] = float(precision(V, F, cnp))
    else:
        m["coverage"] = m["coverage_rms"] = m["precision"] = None
    m["line_chamfer"] = m["lpips"] = m["clip_img"] = None
    m["hidden_lines"] = cfg.render.hidden_lines
    m["perceptual_note"] = "no novel-view surface renders"
    width = cfg.render.line_width_at_512
    if "render_novel" in ctx.inputs and len(curves):
        novel = load_render_set(ctx.inputs["render_novel"])
        ink = render_curves(curves, novel.cameras, width_at_512=width)
        m["line_chamfer"] = float(mean_line_chamfer(list(ink[:, 0].numpy()), list(novel.freestyle[:, 0].numpy())))
        m["line_chamfer_views"] = len(novel.cameras)
        m["line_chamfer_res"] = novel.res
        if novel.surface is not None:  # perceptual metrics are defined at 224^2
            ink224 = render_curves(curves, [c.with_res(224) for c in novel.cameras], width_at_512=width)
            m.update(perceptual_metrics(ink224, resize224(novel.surface), weights_dir=cfg.run.weights_dir or None))
    rs = load_render_set(ctx.inputs["render_turntable"])
    ink = render_curves(curves, rs.cameras, width_at_512=width)
    write_turntable_gif(ctx.out / "turntable.gif", ink, rs.surface)
    atomic_write_json(ctx.out / "metrics.json", m)
    return {"n_curves": m["n_curves"]}


STAGE = Stage(name="eval", task="Evaluate", title="evaluate", inputs=_inputs,
              claims=("eval.*", "render.line_width_at_512", "render.hidden_lines", "run.weights_dir"),
              externals=(), version=3, run=run)
