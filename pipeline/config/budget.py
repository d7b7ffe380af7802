"""The one stroke budget of a run: ``run.n_curves`` (N, ``--curves``, the paper's abstraction control) and what
derives from it.

A result holds at most N strokes, geometric and texture strokes together (a closed ring of k cubics counts k).
Stage I makes ``round(N * stage1.share)`` curves, stage II the rest (one stage alone makes all N); the outline
starts, the final choice's pool and swaps and the texture candidates scale with the counts derived here, so
every preset works for N from 4 to 160 without a second key.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .schema import Config, StageConfig

__all__ = ["stage_curves", "outline_count", "pool_size", "swap_count", "stage_settings", "MIN_POOL",
           "COVERAGE_REFERENCE"]

#: candidates per source in the final choice's pool at N <= 40; above, 10 per stroke of the budget
MIN_POOL = 400
#: the budget the coverage settings are set for (the paper's 40 curves): the mean squared distance from the surface
#: to N strokes scales as 1 / N^2, so below it the coverage target is raised and the coverage weights lowered by
#: (40 / N)^2 (:func:`stage_settings`); above it they stay
COVERAGE_REFERENCE = 40


def stage_curves(cfg: Config, stage: int) -> int:
    """The curves stage ``stage`` (1 or 2) makes: N split by ``stage1.share`` when both stages run (each at
    least one), all N for a stage that runs alone, 0 for a disabled one."""
    n = int(cfg.run.n_curves)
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
    return max(MIN_POOL, 10 * int(cfg.run.n_curves))


def swap_count(cfg: Config, n_kept: int) -> int:
    """The final choice's largest number of swaps: ``stage2.select_swaps`` per kept curve."""
    return int(round(float(cfg.stage2.select_swaps) * int(n_kept)))


def stage_settings(cfg: Config, stage: int) -> StageConfig:
    """Stage ``stage``'s settings (``cfg.stage1`` / ``cfg.stage2``) at the run's budget: below
    :data:`COVERAGE_REFERENCE` strokes the coverage target times (40 / N)^2 and the coverage weights of the final
    choice's swaps and the polish divided by it, so that few strokes draw the most salient lines instead of
    spreading to a coverage only many can reach (cow at N = 10: line precision 0.76 -> 0.85 with the target alone)."""
    st = cfg.stage1 if stage == 1 else cfg.stage2
    n = int(cfg.run.n_curves)
    if n >= COVERAGE_REFERENCE:
        return st
    s = (COVERAGE_REFERENCE / n) ** 2
    return dataclasses.replace(st, coverage_target=st.coverage_target * s, select_swap_lam=st.select_swap_lam / s,
                               polish_lam=st.polish_lam / s, polish_lam_max=st.polish_lam_max / s)
