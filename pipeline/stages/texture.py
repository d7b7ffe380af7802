"""TextureStrokes: stage II's texture strokes, a stage of its own after the geometric curves are final; writes
``curves.json`` (the geometric curves, then the texture strokes) and ``stage.json``.

Without CLIP the line loss sees only what its targets hold, and a stroke on a texture edge is ink off the shape's
lines: optimised or chosen against the Freestyle lines it is traded away, against the Freestyle and texture lines
together it spreads over the texture at twice the geometric price (docs/method.md). So the geometric curves are
made as before and this stage adds the texture to them:

1. the texture lines of the training views' albedo renders (``render.texture_*``) are lifted with the depth maps
   and scored for multi-view stability (:func:`pipeline.evidence.stability.evidence_from_arrays`, kind 1);
2. a budget of ``round(N * min(texture_max_share, T / G))`` strokes, N the geometric curves, T and G the stable
   texture and geometry evidence points (the texture's share of the lines the views agree on);
3. up to twice that many candidates, Béziers fitted to chains of stable texture evidence the curves do not draw,
   chosen to cover that evidence (:func:`texture_curves`);
4. :func:`pipeline.optimize.texture.add_texture_strokes` adds them one by one while the training views' line F
   against all lines rises and their geometric line F stays within ``texture_max_line_loss``.

A mesh without an appearance (no albedo renders) keeps its curves unchanged. In the graph only where
``stage2.texture_strokes`` is on (:func:`texture_active`).
"""

from __future__ import annotations

import numpy as np
import torch

from ..config.schema import Config, StageConfig
from ..io.atomic import atomic_write_json
from .optimize import read_stage_output, write_curves
from .polish import geometric_curves_stage
from .registry import Stage, StageContext, Timings
from .select import optimised

__all__ = ["STAGE", "texture_active", "final_curves_stage", "CURVE_STAGES", "texture_curves", "texture_budget",
           "texture_evidence"]

#: the stages that write a result's curves, in order; the last one in the graph holds the final curves
CURVE_STAGES = ("stage2", "select", "polish", "texture")


def texture_active(cfg: Config) -> bool:
    """Whether the run adds texture strokes to its final curves (where the mesh has an appearance)."""
    return bool(cfg.stage2.texture_strokes) and optimised(cfg.stage2)


def final_curves_stage(cfg: Config) -> str:
    """The stage whose ``curves.json`` holds the run's final curves: texture, polish, select or stage2."""
    return "texture" if texture_active(cfg) else geometric_curves_stage(cfg)


def _inputs(cfg: Config) -> tuple[str, ...]:
    return ("clean", "render_train", geometric_curves_stage(cfg))


def texture_evidence(renders, lines: np.ndarray, cfg: Config) -> dict:
    """The training views' lifted lines (kind 0 Freestyle, kind 1 the texture ``lines`` (V, R, R)) with their
    stability (:func:`pipeline.evidence.stability.texture_evidence`, the evidence stage's settings)."""
    from ..evidence.stability import texture_evidence as lift

    return lift(renders, lines, radius_px=cfg.evidence.radius_px)


def texture_budget(st: StageConfig, ev: dict, n_curves: int) -> tuple[int, dict]:
    """``round(n_curves * min(texture_max_share, T / G))`` strokes beside ``n_curves`` geometric ones, with T, G
    the stable (``>= evidence_min_stability``) texture (kind 1) and geometry (kind 0) evidence points: both are
    lifted line pixels thinned to half a pixel footprint, so their ratio is that of the lengths of texture and
    geometry line the views agree on."""
    kind, stab = np.asarray(ev["kind"]), np.asarray(ev["stability"])
    stable = stab >= st.evidence_min_stability
    n_tex, n_geo = int(((kind == 1) & stable).sum()), int(((kind == 0) & stable).sum())
    share = min(float(st.texture_max_share), n_tex / max(n_geo, 1))
    n = int(round(n_curves * share))
    return n, {"stable_texture_points": n_tex, "stable_geometry_points": n_geo, "share": round(share, 4), "budget": n}


def texture_curves(ev: dict, n: int, st: StageConfig, seed: int, frozen: torch.Tensor | None,
                   cover_cap: float = 0.05) -> torch.Tensor:
    """Up to ``n`` curves (k, 4, 3) fitted to chains of stable texture evidence (kind 1) that the ``frozen`` curves
    do not draw, chosen greedily to cover the stable texture evidence itself (each next chain the one that brings
    most texture points within ``cover_cap`` of a curve): the patterns' borders, each by a few long strokes, not the
    one biggest patch many times. No shorter than ``init_min_length``, not the length prior's ``min_length``:
    an eye or a nostril is a short stroke (blub's texture_recall 0.23 -> 0.49 at the same line F)."""
    from scipy.spatial import cKDTree

    from ..evidence.chains import evidence_curves, thin_points
    from ..geometry.curves import evaluate

    keep = (np.asarray(ev["kind"]) == 1) & (np.asarray(ev["stability"]) >= st.evidence_min_stability)
    if frozen is not None and len(frozen) and keep.any():
        d, _ = cKDTree(evaluate(frozen.double(), 64).reshape(-1, 3).numpy()).query(np.asarray(ev["points"])[keep])
        keep[np.flatnonzero(keep)[d <= 0.02]] = False
    if n <= 0 or keep.sum() < 6:
        return torch.zeros(0, 4, 3)
    sub = {k: np.asarray(v)[keep] for k, v in ev.items() if np.ndim(v) >= 1 and len(v) == len(keep)}
    target = sub["points"][thin_points(sub["points"], sub["stability"], 0.01)]
    return evidence_curves(sub, n, seed=seed, min_weight=st.evidence_min_stability, select="coverage",
                           surface=target, cover_cap=cover_cap, fit_tol=st.evidence_fit_tol,
                           max_turn_deg=st.evidence_max_turn, smooth=st.evidence_smooth,
                           min_length=st.init_min_length).float()


def add_strokes(curves: torch.Tensor, cfg: Config, renders, lines: np.ndarray, timings: Timings
                ) -> tuple[torch.Tensor, dict]:
    """The texture strokes (k, 4, 3) added to ``curves`` (N, 4, 3) for the texture ``lines`` (V, R, R) of the
    training ``renders``, and the record of the choice (module docstring)."""
    from ..optimize.ink import ink_table
    from ..optimize.select import curve_tangle
    from ..optimize.texture import add_texture_strokes
    from ..raster import stroke_width_px
    from ..render.targets import with_texture_lines

    st = cfg.stage2
    with timings("evidence"):
        ev = texture_evidence(renders, lines, cfg)
    n, record = texture_budget(st, ev, len(curves))
    with timings("candidates"):
        cand = texture_curves(ev, 2 * n, st, cfg.run.seed + 31 * 3, curves)
    record["candidates"] = int(len(cand))
    if not len(cand):
        return cand, {**record, "added": 0, "stop": "no candidate"}
    pool = torch.cat([curves.float(), cand])
    width = stroke_width_px(renders.res, cfg.render.line_width_at_512)
    with timings("ink_table"):
        free = renders.freestyle[:, 0].numpy()
        geo = ink_table(pool, renders.cameras, free, width=width, tol_px=st.coverage_floor_px)
        every = ink_table(pool, renders.cameras, with_texture_lines(renders.freestyle, lines)[:, 0].numpy(),
                          width=width, tol_px=st.coverage_floor_px)
    with timings("tangle"):
        _, loops = curve_tangle(cand, renders.cameras)
    allowed = np.concatenate([np.zeros(len(curves), bool), loops <= st.select_max_loops])
    with timings("choose"):
        chosen, steps = add_texture_strokes(geo, every, len(curves), max_new=n, max_loss=st.texture_max_line_loss,
                                            allowed=allowed)
    record.update(steps, added=len(chosen))
    return pool[chosen] if chosen else torch.zeros(0, 4, 3), record


def run(ctx: StageContext) -> dict:
    from ..render.targets import load_render_set, render_texture_lines
    from .render import has_appearance

    cfg = ctx.cfg
    timings = Timings()
    prev = geometric_curves_stage(cfg)
    with timings("load"):
        curves, stages = read_stage_output(ctx.inputs[prev])
        renders = load_render_set(ctx.inputs["render_train"]) if has_appearance(ctx.inputs["clean"]) else None
    lines, why = None, "no appearance"
    if renders is not None and (renders.freestyle is None or renders.freestyle_visible is None):
        why = "no Freestyle renders"
    elif renders is not None:
        with timings("texture_lines"):
            lines = render_texture_lines(renders, cfg.render)
    if lines is None or not len(curves) or not lines.any():
        record = {"added": 0, "stop": why if lines is None else "no texture line" if len(curves) else "no curves"}
        new = torch.zeros(0, 4, 3)
    else:
        new, record = add_strokes(curves, cfg, renders, lines, timings)
    n0 = len(curves)
    curves, stages = torch.cat([curves.float(), new.float()]), list(stages) + [2] * len(new)
    record["texture_curves"] = list(range(n0, len(curves)))
    with timings("write"):
        write_curves(ctx.out, curves, stages)
    summary = {"n_curves_total": int(len(curves)), "texture": record, "timings": timings}
    atomic_write_json(ctx.out / "stage.json", summary)
    return {"n_curves_total": summary["n_curves_total"], "added": record["added"], "stop": record.get("stop"),
            "timings": timings}


STAGE = Stage(name="texture", task="TextureStrokes", title="texture strokes", inputs=_inputs,
              claims=("stage2.texture_*", "render.texture_*", "evidence.radius_px", "stage2.evidence_*",
                      "stage2.init_min_length",
                      "stage2.coverage_floor_px", "stage2.select_max_loops", "run.seed", "render.line_width_at_512"),
              externals=(), version=1, run=run)
