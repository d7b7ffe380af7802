"""The final polish of a stage: the kept curves moved together by gradient on the training views, guarded by
the final choice's own hard scores.

Objective (minimised; all on the training views, ``st`` a :class:`pipeline.config.schema.StageConfig`)::

    - [(1 - polish_visible) * P_soft(hidden-line targets) + polish_visible * P_soft(visible parts, visible lines)]
    - polish_recall * R_soft + lam * coverage + polish_adherence * adherence + w_fold * fold prior

with the saturating soft precision and recall of :mod:`pipeline.losses.precision` (tolerance ``polish_tol_px``),
the coverage term of :func:`pipeline.losses.regularizers.coverage_term`, adherence the squared distance of the
curve samples to the nearest of dense surface samples (the curves stay on the surface). Every ``polish_every``
steps the set is scored as the final choice scores it (line precision / recall at ``coverage_floor_px``, coverage
on 20k surface samples): ``lam`` halves while precision is under ``min(start precision, coverage_floor)`` and
doubles (up to ``polish_lam_max``) while coverage misses ``coverage_target``; the set kept is the scored one with
the highest ``F - select_swap_lam * coverage`` whose precision is not under that floor and whose coverage is no
worse than the start's (or ``coverage_target``, if higher), so the polish never returns a set the choice would
score worse than its input.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence

import numpy as np
import torch

if TYPE_CHECKING:
    from ..config.schema import StageConfig

__all__ = ["PolishTargets", "polish_targets", "polish", "sampled_adherence"]

#: line pixels per view the soft recall scores (a seeded subset)
RECALL_PIXELS = 600
#: views per step the soft recall scores (a seeded subset; the precision scores all)
RECALL_VIEWS = 4
#: steps between visibility updates of the visible-line precision
VISIBILITY_EVERY = 10
#: softness of the soft precision's step, as a share of polish_tol_px (0.26 px at 1.75 px)
PRECISION_SOFTNESS = 0.15
#: the soft recall's step is this many times softer, so that undrawn lines a few pixels away still pull
RECALL_SOFTNESS = 4.0


@dataclass
class PolishTargets:
    """The training views' targets of a polish.

    cameras: V cameras of one resolution R; lines: (V, R, R) hidden-line Freestyle ink in [0, 1];
    dist / dist_visible: (V, 1, R, R) pixel distance to their lines and to the visible-only lines (or None);
    line_px: V (L, 2) subsets of line pixel positions (x, y); scene: raycasting scene of the mesh;
    cover: (P, 3) coverage samples; dense: (Q, 3) adherence samples; score: (S, 3) samples of the hard coverage;
    width: stroke width in pixels at R.
    """

    cameras: Sequence[Any]
    lines: np.ndarray
    dist: torch.Tensor
    dist_visible: torch.Tensor | None
    line_px: list[torch.Tensor]
    scene: Any
    cover: torch.Tensor
    dense: np.ndarray
    score: np.ndarray
    width: float


def polish_targets(renders, V: np.ndarray, F: np.ndarray, *, width: float, seed: int) -> PolishTargets:
    """Targets from a training render set (``renders.freestyle`` required; ``freestyle_visible`` optional) and the
    cleaned mesh ``V`` (n, 3), ``F`` (m, 3) in the normalised frame."""
    from ..geometry.distance import raycasting_scene
    from ..geometry.sampling import sample_surface
    from ..losses.precision import line_distances

    lines = renders.freestyle[:, 0].numpy()
    rng = np.random.default_rng(seed)
    line_px = []
    for m in lines > 0.5:
        yx = np.argwhere(m)
        if len(yx) > RECALL_PIXELS:
            yx = yx[rng.choice(len(yx), RECALL_PIXELS, replace=False)]
        line_px.append(torch.tensor(yx[:, ::-1].copy(), dtype=torch.float32))
    vis = renders.freestyle_visible
    return PolishTargets(
        cameras=renders.cameras, lines=lines, dist=line_distances(lines),
        dist_visible=None if vis is None else line_distances(vis[:, 0].numpy()),
        line_px=line_px,
        scene=raycasting_scene(V, F),
        cover=torch.tensor(np.asarray(sample_surface(V, F, n=8000, seed=seed + 1)), dtype=torch.float32),
        dense=np.asarray(sample_surface(V, F, n=300_000, seed=seed + 2)),
        score=np.asarray(sample_surface(V, F, n=20000, seed=seed + 3), dtype=np.float64), width=float(width))


def sampled_adherence(points: torch.Tensor, dense: np.ndarray, tree: Any) -> torch.Tensor:
    """Mean squared distance of ``points`` (M, 3) to their nearest of the surface samples ``dense`` (Q, 3)
    (``tree``: a ``scipy.spatial.cKDTree`` of them); the gradient pulls each point towards that sample."""
    near = torch.tensor(dense[tree.query(points.detach().numpy())[1]], dtype=points.dtype)
    return (points - near).pow(2).sum(-1).mean()


def _visible(curves: torch.Tensor, tg: PolishTargets, n: int) -> torch.Tensor:
    """(V, C, n - 1) 1 where a segment's midpoint is seen from the view (the visible metric's ray test)."""
    from ..evaluate.lines import hidden_samples
    from ..geometry.curves import evaluate

    p = evaluate(curves.detach(), n)
    mid = (0.5 * (p[:, 1:] + p[:, :-1])).reshape(-1, 3).numpy()
    seen = np.stack([~hidden_samples(mid, cam.eye, tg.scene) for cam in tg.cameras])
    return torch.tensor(seen, dtype=torch.float32).reshape(len(tg.cameras), len(curves), n - 1)


def _hard(curves: torch.Tensor, tg: PolishTargets, tol_px: float) -> dict[str, float]:
    """The final choice's scores of the whole set: line precision / recall / F on the training views at
    ``tol_px`` and coverage on ``tg.score``."""
    from .select import ink_table, set_scores, surface_distances

    table = ink_table(curves, tg.cameras, tg.lines, tol_px=tol_px, width=tg.width)
    return set_scores(table, surface_distances(curves, tg.score), range(len(curves)))


def polish(curves: torch.Tensor, tg: PolishTargets, st: "StageConfig", *, seed: int, n: int = 48,
           timings: dict | None = None) -> tuple[torch.Tensor, dict]:
    """Polish ``curves`` (N, 4, 3) for ``st.polish_steps`` steps (module docstring); returns the kept set
    (N, 4, 3) and a record (scores before and after, the step kept, the coverage weight at each check).
    ``timings`` (a :class:`pipeline.stages.registry.Timings` or a dict) gets the seconds of the gradient steps
    (``steps``) and of the hard scores (``checks``)."""
    from scipy.spatial import cKDTree

    from ..geometry.curves import evaluate
    from ..losses.precision import soft_line_precision, soft_line_recall
    from ..losses.regularizers import coverage_term, fold_prior

    t0 = time.perf_counter()
    t_checks = 0.0
    start = curves.detach().float()
    s0 = _hard(start, tg, st.coverage_floor_px)
    floor = min(s0["precision"], st.coverage_floor) if st.coverage_floor > 0 else s0["precision"]
    cover_cap = max(s0["coverage"], st.coverage_target)

    def crit(s: dict) -> float:
        return s["f"] - st.select_swap_lam * s["coverage"]

    best, best_crit, best_step = start, crit(s0), 0
    tree = cKDTree(tg.dense)
    rng = np.random.default_rng(seed)
    c = start.clone().requires_grad_(True)
    opt = torch.optim.Adam([c], lr=st.polish_lr)
    lam, lam_max = st.polish_lam, st.polish_lam_max or st.polish_lam
    vis, checks = None, []
    use_visible = st.polish_visible > 0 and tg.dist_visible is not None
    temp = PRECISION_SOFTNESS * st.polish_tol_px
    for step in range(1, st.polish_steps + 1):
        if use_visible and (step - 1) % VISIBILITY_EVERY == 0:
            vis = _visible(c, tg, n)
        p = evaluate(c, n).reshape(-1, 3)
        prec = soft_line_precision(c, tg.cameras, tg.dist, tol_px=st.polish_tol_px, temp_px=temp, n=n)
        if use_visible:
            prec = (1 - st.polish_visible) * prec + st.polish_visible * soft_line_precision(
                c, tg.cameras, tg.dist_visible, tol_px=st.polish_tol_px, temp_px=temp, n=n, visible=vis)
        loss = -prec + lam * coverage_term(tg.cover, p) + st.polish_adherence * sampled_adherence(p, tg.dense, tree)
        if st.polish_recall > 0:
            views = sorted(rng.choice(len(tg.cameras), min(RECALL_VIEWS, len(tg.cameras)), replace=False))
            loss = loss - st.polish_recall * soft_line_recall(
                c, [tg.cameras[v] for v in views], [tg.line_px[v] for v in views],
                tol_px=st.polish_tol_px, temp_px=RECALL_SOFTNESS * temp, n=n)
        if st.w_fold > 0:
            loss = loss + st.w_fold * fold_prior(c, st.fold_max_ratio)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % st.polish_every == 0 or step == st.polish_steps:
            t1 = time.perf_counter()
            s = _hard(c.detach(), tg, st.coverage_floor_px)
            t_checks += time.perf_counter() - t1
            checks.append({"step": step, "lam": lam, **s})
            if s["precision"] >= floor and s["coverage"] <= cover_cap and crit(s) > best_crit:
                best, best_crit, best_step = c.detach().clone(), crit(s), step
            if s["precision"] < floor:
                lam = lam / 2
            elif s["coverage"] > st.coverage_target:
                lam = min(2 * lam, lam_max)
    record = {"steps": st.polish_steps, "kept_step": best_step, "floor": floor, "coverage_cap": cover_cap, "before": s0,
              "after": next((ck for ck in checks if ck["step"] == best_step), s0), "checks": checks,
              "seconds": time.perf_counter() - t0}
    if timings is not None:
        timings["steps"] = round(record["seconds"] - t_checks, 3)
        timings["checks"] = round(t_checks, 3)
    return best, record
