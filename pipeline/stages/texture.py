"""TextureStrokes: stage II's texture strokes, a stage of its own after the geometric curves are final; writes
``curves.json`` (the geometric curves, then the texture strokes) and ``stage.json``.

Without CLIP the line loss sees only what its targets hold, and a stroke on a texture edge is ink off the shape's
lines: optimised or chosen against the Freestyle lines it is traded away, against the Freestyle and texture lines
together it spreads over the texture at twice the geometric price (docs/method.md). So the geometric curves are
made as before and this stage adds the texture to them:

1. the surface's colour edges (:func:`pipeline.mesh.colour_edges.texture_edge_points` of the cleaned mesh's
   appearance: the texture image's edges through the UVs, vertex and material colour borders), where the file
   says the colour changes, on the surface itself; those within :data:`DRAW_RADIUS` of the geometric curves are
   drawn already;
2. up to twice the budget of ``round(N * texture_max_share)`` strokes (N the geometric curves) as candidates,
   Béziers fitted to chains of the undrawn points, chosen to cover them (:func:`texture_curves`);
3. :func:`pipeline.optimize.texture.add_texture_strokes` adds them by exchange rate, colour edge drawn per
   training-view geometric line F lost, while that F stays within ``texture_max_line_loss``: the texture gets as
   many strokes as it has edges worth their price, an untextured mesh none.

(The albedo renders' texture lines lifted with the depth maps, the stable texture evidence of
:func:`pipeline.evidence.stability.texture_evidence`, see the texture from 224 px views: thin legs and small
eyes are lost within the silhouette inset, and fox's stroke budget by stable texture / geometry evidence was 3.
They were this stage's evidence until 93f2a3c (2026-12-18) and remain the keypoints' and Refine's texture lines.)

A mesh without an appearance keeps its curves unchanged. In the graph only where ``stage2.texture_strokes`` is on
(:func:`texture_active`).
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

__all__ = ["STAGE", "texture_active", "final_curves_stage", "CURVE_STAGES", "texture_curves", "colour_edges",
           "DRAW_RADIUS"]

#: the stages that write a result's curves, in order; the last one in the graph holds the final curves
CURVE_STAGES = ("stage2", "select", "polish", "texture")
#: a curve draws the colour edge within this distance (normalised frame; the tolerance ``texture_recall`` counts)
DRAW_RADIUS = 0.02


def texture_active(cfg: Config) -> bool:
    """Whether the run adds texture strokes to its final curves (where the mesh has an appearance)."""
    return bool(cfg.stage2.texture_strokes) and optimised(cfg)


def final_curves_stage(cfg: Config) -> str:
    """The stage whose ``curves.json`` holds the run's final curves: texture, polish, select or stage2."""
    return "texture" if texture_active(cfg) else geometric_curves_stage(cfg)


def _inputs(cfg: Config) -> tuple[str, ...]:
    return ("clean", "render_train", geometric_curves_stage(cfg))


def colour_edges(clean_dir) -> np.ndarray:
    """(P, 3) the cleaned mesh's colour-edge points (:func:`pipeline.mesh.colour_edges.texture_edge_points`; (0, 3)
    without an appearance)."""
    from ..mesh.colour_edges import texture_edge_points
    from .clean import clean_appearance

    V, F, uv, image, colors = clean_appearance(clean_dir)
    return texture_edge_points(V, F, uv, image, colors)


def texture_curves(points: np.ndarray, n: int, st: StageConfig, seed: int, frozen: torch.Tensor | None
                   ) -> torch.Tensor:
    """Up to ``n`` curves (k, 4, 3) fitted to chains of the colour-edge ``points`` (P, 3) that the ``frozen``
    curves do not draw (within :data:`DRAW_RADIUS`), chosen greedily to cover those points (each next chain the one
    that brings most of them within 0.05 of a curve): the patterns' borders, each by a few long strokes, not the
    one biggest patch many times. No shortest length: an eye or a dark hoof is a short stroke."""
    from scipy.spatial import cKDTree

    from ..evidence.chains import evidence_curves
    from ..geometry.curves import evaluate

    rest = np.asarray(points, np.float64)
    if frozen is not None and len(frozen) and len(rest):
        d, _ = cKDTree(evaluate(frozen.double(), 256).reshape(-1, 3).numpy()).query(rest)
        rest = rest[d > DRAW_RADIUS]
    if n <= 0 or len(rest) < 6:
        return torch.zeros(0, 4, 3)
    ev = {"points": rest, "stability": np.ones(len(rest)), "kind": np.ones(len(rest), np.int8)}
    return evidence_curves(ev, n, seed=seed, min_weight=0.5, select="coverage", surface=rest, cover_cap=0.05,
                           fit_tol=st.evidence_fit_tol, max_turn_deg=st.evidence_max_turn, smooth=st.evidence_smooth,
                           min_length=0.0, min_points=3).float()


def add_strokes(curves: torch.Tensor, cfg: Config, renders, points: np.ndarray, timings: Timings
                ) -> tuple[torch.Tensor, dict]:
    """The texture strokes (k, 4, 3) added to ``curves`` (N, 4, 3) for the colour-edge ``points`` (P, 3), priced
    on the training ``renders``' Freestyle lines, and the record of the choice (module docstring)."""
    from ..optimize.ink import ink_table
    from ..optimize.select import curve_tangle
    from ..optimize.texture import add_texture_strokes, drawn_points
    from ..raster import stroke_width_px

    st = cfg.stage2
    n = int(round(len(curves) * float(st.texture_max_share)))
    record: dict = {"colour_edge_points": int(len(points)), "budget": n}
    with timings("candidates"):
        cand = texture_curves(points, 2 * n, st, cfg.run.seed + 31 * 3, curves)
    record["candidates"] = int(len(cand))
    if not len(cand):
        return cand, {**record, "added": 0, "stop": "no candidate"}
    pool = torch.cat([curves.float(), cand])
    with timings("ink_table"):
        geo = ink_table(pool, renders.cameras, renders.freestyle[:, 0].numpy(),
                        width=stroke_width_px(renders.res, cfg.render.line_width_at_512), tol_px=st.coverage_floor_px)
        covers = drawn_points(pool, points, DRAW_RADIUS)
    with timings("tangle"):
        _, loops = curve_tangle(cand, renders.cameras)
    allowed = np.concatenate([np.zeros(len(curves), bool), loops <= st.select_max_loops])
    with timings("choose"):
        chosen, steps = add_texture_strokes(geo, covers, len(points), len(curves), max_new=n,
                                            max_loss=st.texture_max_line_loss, allowed=allowed)
    record.update(steps, added=len(chosen))
    return pool[chosen] if chosen else torch.zeros(0, 4, 3), record


def run(ctx: StageContext) -> dict:
    from ..render.targets import load_render_set
    from .render import has_appearance

    cfg = ctx.cfg
    timings = Timings()
    prev = geometric_curves_stage(cfg)
    with timings("load"):
        curves, stages = read_stage_output(ctx.inputs[prev])
        textured = has_appearance(ctx.inputs["clean"])
        renders = load_render_set(ctx.inputs["render_train"]) if textured else None
    points, why = None, "no appearance"
    if renders is not None and renders.freestyle is None:
        why = "no Freestyle renders"
    elif renders is not None:
        with timings("colour_edges"):
            points = colour_edges(ctx.inputs["clean"])
    if points is None or not len(curves) or not len(points):
        record = {"added": 0, "stop": why if points is None else "no colour edge" if len(curves) else "no curves"}
        new = torch.zeros(0, 4, 3)
    else:
        new, record = add_strokes(curves, cfg, renders, points, timings)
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
              claims=("stage2.texture_*", "stage2.evidence_fit_tol", "stage2.evidence_max_turn",
                      "stage2.evidence_smooth", "stage2.coverage_floor_px", "stage2.select_max_loops",
                      "run.seed", "render.line_width_at_512"),
              externals=(), version=2, run=run)
