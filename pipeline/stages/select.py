"""SelectCurves: the final choice of curves after stage II, a stage of its own (a ``stage2.select_*`` key reruns it,
the polish and the evaluation, not stage II); writes ``curves.json`` and ``stage.json``.

The optimised curves of both stages are pooled with the raw candidates they came from (lifted outlines,
stable-evidence chains, chords through the worst-covered surface, pieces of the mesh's contour generators) and
:func:`pipeline.optimize.select.choose` keeps the set that scores best on the training views (greedy sets for
``select_lams``, then ``select_swaps`` swaps). The stage is in the graph only where it does something
(:func:`select_active`); otherwise the polish or the evaluation read stage II's curves.
"""

from __future__ import annotations

import torch

from ..config.budget import BUDGET_KEYS, budget_params, stage_curves, swap_count
from ..config.schema import Config, StageConfig
from ..io.atomic import atomic_write_json
from .clean import load_clean_mesh
from .optimize import read_stage_output, write_curves
from .pool import (coverage_samples, pool_allowed, pool_ink_table, raw_candidates, read_pool, shortest_joining, target_lines)
from .registry import Stage, StageContext, Timings

__all__ = ["STAGE", "select_active", "raw_candidates", "select_final", "target_lines"]



def optimised(cfg: Config) -> bool:
    """Whether stage II optimises curves (the final choice and the polish work on optimised curves only)."""
    return stage_curves(cfg, 2) > 0 and cfg.stage2.init != "contours"


def select_active(cfg: Config) -> bool:
    """Whether the run makes a final choice after stage II."""
    st = cfg.stage2
    return optimised(cfg) and bool(st.select_lams or st.select_swaps)


def run(ctx: StageContext) -> dict:
    from ..render.targets import load_render_set

    cfg = ctx.cfg
    timings = Timings()
    with timings("load"):
        V, F, _ = load_clean_mesh(ctx.inputs["clean"])
        renders = load_render_set(ctx.inputs["render_train"])
        pool = read_pool(ctx.inputs["pool"])
        curves, stages = read_stage_output(ctx.inputs["stage2"])
    record = None
    if len(curves) and renders.freestyle is not None:
        curves, stages, record = select_final(curves, stages, 2, cfg, renders, None, V, F, timings, pool=pool)
    with timings("write"):
        write_curves(ctx.out, curves, stages)
    summary = {"n_curves_total": int(len(curves)), "select": record, "timings": timings}
    atomic_write_json(ctx.out / "stage.json", summary)
    return {"n_curves_total": summary["n_curves_total"], "timings": timings,
            "sources": (record or {}).get("sources"), "swaps": len((record or {}).get("swaps", []))}


def select_final(curves: torch.Tensor, stages: list[int], stage: int, cfg: Config, renders, ev: dict | None, V, F,
                 timings: Timings | None = None, pool: tuple | None = None
                 ) -> tuple[torch.Tensor, list[int], dict]:
    """The final curves, chosen from the pool of ``curves`` (N, 4, 3; ``stages`` their labels) and the
    :func:`raw_candidates` (outlines, stable-evidence chains, with ``select_chords`` chords through the parts
    of the surface the curves cover worst, with ``select_mesh_contours`` the mesh's contour generators) by
    :func:`pipeline.optimize.select.choose` on the training views (coverage on 20k samples of the mesh ``V``,
    ``F``; the naive contours as well cost 40 s and changed nothing measurable on spot and cow): greedy sets
    (``select_lams``), then swaps (``select_swaps``), the chosen set no wigglier on average than
    ``select_max_turning`` (or the optimised curves) and without candidates that loop in more than
    ``select_max_loops`` of the views or, with the length prior on, are shorter than its ``min_length``.
    Returns the kept curves (stage I first), their labels (``stage`` for a raw candidate) and the record of
    the choice; ``timings`` gets the seconds of its steps. ``pool``: the candidates that do not depend on
    ``curves``, their tangle and their ink table, made beforehand (:func:`pipeline.stages.pool.read_pool`; ``ev``
    is then unused): the same choice as without it."""
    import numpy as np

    from ..geometry.curves import lengths
    from ..optimize.ink import concat_tables, ink_table, table_part, table_subset
    from ..optimize.select import choose, curve_tangle, surface_distances
    from ..raster import stroke_width_px

    st: StageConfig = cfg.stage1 if stage == 1 else cfg.stage2
    t = timings if timings is not None else Timings()
    with t("distances"):
        surface = coverage_samples(cfg, V, F)
        d2_own = surface_distances(curves.float(), surface)
    chords = (surface, d2_own.min(axis=0)) if st.select_chords else None
    with t("pool"):
        if pool is None:
            raw = raw_candidates(cfg, stage, renders, ev, chords=chords,
                                 mesh=(V, F) if st.select_mesh_contours else None)
        else:  # raw_candidates' order: outline, evidence, cover, mesh
            from ..optimize.select import coverage_candidates

            made = dict(pool[0])
            extra = {} if chords is None else {"cover": coverage_candidates(*chords)}
            raw = {**{k: v for k, v in made.items() if k != "mesh"}, **extra,
                   **({"mesh": made["mesh"]} if "mesh" in made else {})}
    pool_curves = torch.cat([curves.float(), *raw.values()])
    source = ["stage"] * len(curves) + [k for k, v in raw.items() for _ in range(len(v))]
    with t("ink_table"):
        if pool is None:
            table = ink_table(pool_curves, renders.cameras, target_lines(cfg, renders)[:, 0].numpy(),
                              tol_px=st.coverage_floor_px,
                              width=stroke_width_px(renders.res, cfg.render.line_width_at_512))
        else:  # the pool's candidates were drawn by the pool stage: only the optimised curves and the chords here
            parts, at = [pool_ink_table(cfg, renders, curves.float())], 0
            for k, v in raw.items():
                if k in extra:
                    parts.append(pool_ink_table(cfg, renders, v))
                else:
                    parts.append(table_part(pool[2], at, at + len(v)))
                    at += len(v)
            table = concat_tables(parts)
    with t("tangle"):
        if pool is None:
            turning, loops = curve_tangle(pool_curves, renders.cameras)
        else:  # the pool's tangle was measured with it; the optimised curves' and the chords' here
            fresh = torch.cat([curves.float(), *extra.values()])
            t_new, l_new = curve_tangle(fresh, renders.cameras)
            n_own = len(curves)
            parts_t, parts_l = [t_new[:n_own]], [l_new[:n_own]]
            for k in raw:
                if k in extra:
                    parts_t.append(t_new[n_own:]), parts_l.append(l_new[n_own:])
                else:
                    parts_t.append(pool[1][k][0]), parts_l.append(pool[1][k][1])
            turning, loops = np.concatenate(parts_t), np.concatenate(parts_l)
    allowed = pool_allowed(cfg, pool_curves, loops) if stage == 2 else loops <= st.select_max_loops
    if stage != 2 and shortest_joining(st) > 0:
        allowed &= lengths(pool_curves.double(), 32).numpy() >= shortest_joining(st)
    # the choice works on the optimised curves and the candidates it may take (a looping or too short one is never
    # scored): the same choice as on the whole pool, on about half of it
    keep = np.concatenate([np.arange(len(curves)), np.flatnonzero(allowed[len(curves):]) + len(curves)])
    with t("distances"):
        rest = keep[len(curves):]
        d2_rest = np.zeros((len(rest), len(surface)))
        row = np.full(len(rest), -1, np.int64)
        if pool is not None:  # the pool's candidates' distances were measured by the pool stage
            at = _pool_order(len(curves), dict(pool[0]), raw, extra)[rest]
            row = np.where(at >= 0, pool[3][0][np.maximum(at, 0)], -1)
            d2_rest[row >= 0] = pool[3][1][row[row >= 0]]
        if (row < 0).any():
            d2_rest[row < 0] = surface_distances(pool_curves[rest[row < 0]], surface)
        d2 = np.concatenate([d2_own, d2_rest])
    with t("choose"):
        sub, record = choose(table_subset(table, keep), d2, range(len(curves)), st.select_lams,
                             floor=st.coverage_floor, target=st.coverage_target, turning=turning[keep],
                             max_turning=st.select_max_turning, allowed=allowed[keep], swaps=swap_count(cfg, len(curves)),
                             swap_lam=st.select_swap_lam, swap_mu=st.select_swap_mu)
    chosen = [int(keep[i]) for i in sub]
    for sw in record["swaps"]:
        sw["out"], sw["in"] = int(keep[sw["out"]]), int(keep[sw["in"]])
    label = [stages[i] if i < len(curves) else stage for i in range(len(pool_curves))]
    chosen = sorted(chosen, key=lambda i: (label[i], i))
    record["sources"] = {k: sum(source[i] == k for i in chosen) for k in dict.fromkeys(source)}
    record["pool"], record["allowed"] = len(pool_curves), int(allowed.sum())
    record["turning"] = {"optimised": float(turning[: len(curves)].mean()), "final": float(turning[chosen].mean())}
    for sw in record["swaps"]:
        sw["in_source"] = source[sw["in"]]
    return pool_curves[chosen], [label[i] for i in chosen], record


def _pool_order(n_own: int, made: dict, raw: dict, extra: dict):
    """For every curve of the final choice's pool (the ``n_own`` optimised curves, then ``raw`` by source), its
    index in the pool stage's order (``made`` by source), or -1 for the optimised curves and the ``extra`` ones."""
    import numpy as np

    start, at = {}, 0
    for k, v in made.items():
        start[k], at = at, at + len(v)
    parts = [np.full(n_own, -1, np.int64)]
    for k, v in raw.items():
        parts.append(np.full(len(v), -1, np.int64) if k in extra else start[k] + np.arange(len(v)))
    return np.concatenate(parts)


STAGE = Stage(name="select", task="SelectCurves", title="final choice", inputs=("clean", "render_train", "pool", "stage2"),
              claims=("stage2.select_*", "stage2.init", "stage1.share", "stage1.enabled", "stage2.enabled"), externals=(), version=2, run=run,
              params=budget_params, params_read=BUDGET_KEYS)
