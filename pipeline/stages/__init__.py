"""The pipeline's stages, one module each, and :data:`STAGES`, the registry every cache key and luigi task
is derived from (see :mod:`pipeline.stages.registry`). Adding a stage: one module plus one entry here."""

from __future__ import annotations

from . import clean, evaluate, evidence, keypoints, optimize, polish, pool, render, sdf, select, strokes
from .registry import Stage, StageContext, stage_keys

__all__ = ["STAGES", "Stage", "StageContext", "keys_for", "FINAL"]

STAGES: dict[str, Stage] = {s.name: s for s in (
    clean.STAGE,
    render.TRAIN,
    render.NOVEL,
    render.TURNTABLE,
    evidence.STAGE,
    sdf.STAGE,
    keypoints.STAGE,
    optimize.STAGE1,
    optimize.STAGE2,
    pool.STAGE,
    select.STAGE,
    polish.STAGE,
    strokes.STAGE,
    evaluate.STAGE,
)}

#: the stage whose completion makes a result (Abstract requires it)
FINAL = "eval"


def keys_for(cfg, externals: dict[str, str]) -> dict[str, str]:
    """Cache keys of every stage the final stage needs, for this config and these externals."""
    return stage_keys(STAGES, cfg, externals, (FINAL,))
