"""The one stroke budget of a run: ``run.n_curves`` (N, ``--curves``, the paper's abstraction control) and what
derives from it.

A result holds at most N strokes, geometric and texture strokes together (a closed ring of k cubics counts k).
The geometric stages optimise M = max(N, ``run.optimise_min``) curves where FinalStrokes makes the final choice
(``stage2.stroke_choice``), N otherwise: stage I makes ``round(M * stage1.share)``, stage II the rest (one stage
alone makes all M); the outline starts, the final choice's pool and swaps scale with the counts derived here, so
every preset works for N from 4 to 160. Below ``optimise_min`` the result is the N strokes of the optimised M that
draw the lines best: the levels nest (fewer strokes are the most salient of the same lines, not a coarser
optimisation spread thin), and a lower level reuses the cached optimisation (the stages see M, not N:
:func:`budget_params`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .schema import Config

__all__ = ["optimised_curves", "budget_params", "BUDGET_KEYS", "stage_curves", "outline_count", "pool_size", "swap_count",
           "MIN_POOL"]

#: candidates per source in the final choice's pool at M <= 40; above, 10 per optimised curve
MIN_POOL = 400


#: the config keys :func:`budget_params` reads
BUDGET_KEYS = ("run.n_curves", "run.optimise_min", "stage2.stroke_choice")


def optimised_curves(cfg: Config) -> int:
    """M, the curves the geometric stages optimise: max(N, ``run.optimise_min``) where FinalStrokes chooses the N
    strokes (``stage2.stroke_choice``), N where the polished curves are the result."""
    n = int(cfg.run.n_curves)
    return max(n, int(cfg.run.optimise_min)) if cfg.stage2.stroke_choice else n


def budget_params(cfg: Config) -> dict[str, int]:
    """The budget as the geometric stages see it, for their cache keys (:attr:`pipeline.stages.registry.Stage.params`):
    ``run.n_curves`` is M, so N = 10 and N = 40 share the optimisation where ``optimise_min`` is 40."""
    return {"run.n_curves": optimised_curves(cfg)}


def stage_curves(cfg: Config, stage: int) -> int:
    """The curves stage ``stage`` (1 or 2) makes: M (:func:`optimised_curves`) split by ``stage1.share`` when both
    stages run (each at least one), all M for a stage that runs alone, 0 for a disabled one."""
    n = optimised_curves(cfg)
    one, two = cfg.stage1.enabled, cfg.stage2.enabled
    if stage == 1:
        if not one:
            return 0
        return n if not two else min(n - 1, max(1, int(round(n * float(cfg.stage1.share)))))
    if not two:
        return 0
    return n - stage_curves(cfg, 1)


def outline_count(cfg: Config, stage: int) -> int:
    """How many of the stage's curves start on lifted outlines (``outline_share`` of its count)."""
    st = cfg.stage1 if stage == 1 else cfg.stage2
    n = stage_curves(cfg, stage)
    return min(n, int(round(n * float(st.outline_share))))


def pool_size(cfg: Config) -> int:
    """Candidates per source (outlines, evidence chains, mesh contour pieces) in the final choice's pool."""
    return max(MIN_POOL, 10 * optimised_curves(cfg))


def swap_count(cfg: Config, n_kept: int) -> int:
    """The final choice's largest number of swaps: ``stage2.select_swaps`` per kept curve."""
    return int(round(float(cfg.stage2.select_swaps) * int(n_kept)))
