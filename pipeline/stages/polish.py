"""Polish: the final polish of the kept geometric curves, a stage of its own (a ``stage2.polish_*`` key reruns it and the
evaluation, nothing upstream); writes ``curves.json`` and ``stage.json``.

The curves of the final choice (or of stage II where the run makes none) move together by gradient on the
training views, guarded by the final choice's own scores (:func:`pipeline.optimize.polish.polish`). In the graph
only where ``stage2.polish_steps > 0`` (:func:`polish_active`).
"""

from __future__ import annotations

from ..config.schema import Config
from ..io.atomic import atomic_write_json
from .clean import load_clean_mesh
from .optimize import read_stage_output, write_curves
from .registry import Stage, StageContext, Timings
from .select import optimised, select_active

__all__ = ["STAGE", "polish_active", "geometric_curves_stage"]


def polish_active(cfg: Config) -> bool:
    """Whether the run polishes its final curves."""
    return optimised(cfg) and cfg.stage2.polish_steps > 0


def geometric_curves_stage(cfg: Config) -> str:
    """The stage whose ``curves.json`` holds the run's final geometric curves (the texture strokes are added to
    them, :mod:`.texture`): polish, select or stage2."""
    return "polish" if polish_active(cfg) else "select" if select_active(cfg) else "stage2"


def _inputs(cfg: Config) -> tuple[str, ...]:
    return ("clean", "render_train", "select" if select_active(cfg) else "stage2")


def run(ctx: StageContext) -> dict:
    from ..optimize.polish import polish, polish_targets
    from ..raster import stroke_width_px
    from ..render.targets import load_render_set

    cfg = ctx.cfg
    st = cfg.stage2
    timings = Timings()
    prev = "select" if "select" in ctx.inputs else "stage2"
    with timings("load"):
        V, F, _ = load_clean_mesh(ctx.inputs["clean"])
        renders = load_render_set(ctx.inputs["render_train"])
        curves, stages = read_stage_output(ctx.inputs[prev])
    record = None
    if len(curves) and renders.freestyle is not None:
        seed = cfg.run.seed + 31 * 2
        with timings("targets"):
            targets = polish_targets(renders, V, F, width=stroke_width_px(renders.res, cfg.render.line_width_at_512),
                                     seed=seed)
        curves, record = polish(curves, targets, st, seed=seed, timings=timings)
    with timings("write"):
        write_curves(ctx.out, curves, stages)
    summary = {"n_curves_total": int(len(curves)), "polish": record, "timings": timings}
    atomic_write_json(ctx.out / "stage.json", summary)
    return {"n_curves_total": summary["n_curves_total"], "timings": timings,
            "kept_step": (record or {}).get("kept_step")}


STAGE = Stage(name="polish", task="Polish", title="final polish", inputs=_inputs,
              claims=("stage2.polish_*", "stage2.select_swap_lam"), externals=(), version=2, run=run)
