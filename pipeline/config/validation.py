"""The checks of a resolved configuration (:func:`validate`, re-exported by :mod:`pipeline.config.schema`):
values no run can use raise one :class:`~pipeline.errors.ConfigError` line."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from ..errors import ConfigError
from ..geometry.frame import UP_AXES
from ..models.modes import MODES as ENCODER_MODES
from .sections import validate_sections

if TYPE_CHECKING:
    from .schema import Config, StageConfig

__all__ = ["validate"]


def validate(cfg: Config) -> None:
    """Raise :class:`ConfigError` for values no run can use."""
    def need(ok: bool, msg: str) -> None:
        if not ok:
            raise ConfigError(f"bad config: {msg}")

    need(cfg.run.encoder in ENCODER_MODES, f"run.encoder must be one of {', '.join(ENCODER_MODES)}, got '{cfg.run.encoder}'")
    need(cfg.run.threads >= 0, "run.threads must be >= 0")
    need(cfg.views.radius > 1.0, "views.radius must be > 1 (the mesh fills the unit sphere)")
    need(0 < cfg.views.fov_deg < 180, "views.fov_deg must be in (0, 180)")
    need(cfg.views.n_elev >= 1 and cfg.views.n_azim >= 1, "views.n_elev and views.n_azim must be >= 1")
    need(16 <= cfg.views.res <= 2048, "views.res must be in [16, 2048]")
    need(16 <= cfg.eval.res <= 2048, "eval.res must be in [16, 2048]")
    need(0 <= cfg.eval.turntable_hidden <= 1, f"eval.turntable_hidden must be in [0, 1], got {cfg.eval.turntable_hidden}")
    need(cfg.eval.turntable_samples >= 0, f"eval.turntable_samples must be >= 0 (0 = render.surface_samples), got {cfg.eval.turntable_samples}")
    r = cfg.render
    need(r.texture_sigma > 0 and 0 <= r.texture_low <= r.texture_high and r.texture_inset_px >= 0,
         f"render.texture_sigma must be > 0, 0 <= texture_low <= texture_high and texture_inset_px >= 0, got "
         f"{r.texture_sigma}, {r.texture_low}, {r.texture_high}, {r.texture_inset_px}")
    need(r.min_line_at_512 >= 0, f"render.min_line_at_512 must be >= 0 (0 = every chain), got {r.min_line_at_512}")
    need(cfg.mesh.decimate_target >= 100, "mesh.decimate_target must be >= 100")
    need(100 <= cfg.mesh.work_target <= cfg.mesh.work_faces,
         f"mesh.work_target must be in [100, mesh.work_faces], got {cfg.mesh.work_target} "
         f"(work_faces {cfg.mesh.work_faces})")
    need(cfg.mesh.up in UP_AXES,
         f"mesh.up (--up, the file's up axis) must be one of {', '.join(UP_AXES)}, got '{cfg.mesh.up}'")
    for name in ("stage1", "stage2"):
        st: StageConfig = getattr(cfg, name)
        need(0.0 < st.share < 1.0, f"{name}.share must be in (0, 1), got {st.share}")
        need(st.iterations >= 0, f"{name}.iterations must be >= 0")
        need(st.lr > 0 and math.isfinite(st.lr), f"{name}.lr must be > 0")
        need(st.samples_per_curve >= 2, f"{name}.samples_per_curve must be >= 2")
        need(st.views_per_iter >= 1, f"{name}.views_per_iter must be >= 1")
        need(st.val_every >= 1 and st.checkpoint_every >= 1, f"{name}.val_every and checkpoint_every must be >= 1")
        need(st.pyramid_levels >= 1, f"{name}.pyramid_levels must be >= 1")
        need(len(st.layer_weights) == 5, f"{name}.layer_weights must have 5 entries")
        need(st.fc_distance in ("cosine", "mse"), f"{name}.fc_distance must be cosine or mse")
        need(st.ndc_reduction in ("sum", "mean"), f"{name}.ndc_reduction must be sum or mean")
        need(st.init in ("furthest", "evidence", "contours", "keypoints"),
             f"{name}.init must be furthest, evidence, contours or keypoints")
        need(st.curves_per_keypoint >= 1, f"{name}.curves_per_keypoint must be >= 1")
        need(st.fold_max_ratio >= 1.0, f"{name}.fold_max_ratio must be >= 1")
        need(st.outline_views >= 1, f"{name}.outline_views must be >= 1")
        need(st.init_select in ("score", "coverage"), f"{name}.init_select must be 'score' or 'coverage', got {st.init_select!r}")
        need(0 < st.evidence_max_turn <= 180, f"{name}.evidence_max_turn must be in (0, 180]")
        need(0 < st.outline_max_turn <= 180, f"{name}.outline_max_turn must be in (0, 180]")
        need(st.coverage_points >= 1, f"{name}.coverage_points must be >= 1")
        need(0 <= st.coverage_floor <= 1, f"{name}.coverage_floor must be in [0, 1], got {st.coverage_floor}")
        for k in ("cover_cap", "outline_fit_tol", "evidence_fit_tol", "init_min_length"):
            need(getattr(st, k) > 0, f"{name}.{k} must be > 0")
        need(0 <= st.outline_share <= 1, f"{name}.outline_share must be in [0, 1], got {st.outline_share}")
        for k in ("outline_support", "evidence_smooth", "outline_smooth", "w_coverage",
                  "coverage_target", "coverage_floor_px", "w_coverage_max"):
            need(getattr(st, k) >= 0, f"{name}.{k} must be >= 0")
        need(all(lam >= 0 for lam in st.select_lams), f"{name}.select_lams must all be >= 0")
        for k in ("select_swaps", "select_swap_lam", "select_swap_mu", "select_max_turning"):
            need(getattr(st, k) >= 0, f"{name}.{k} must be >= 0")
        for k in ("polish_steps", "polish_lam", "polish_lam_max", "polish_recall", "polish_adherence"):
            need(getattr(st, k) >= 0, f"{name}.{k} must be >= 0")
        for k in ("polish_lr", "polish_tol_px", "polish_every"):
            need(getattr(st, k) > 0, f"{name}.{k} must be > 0")
        need(0 <= st.polish_visible <= 1, f"{name}.polish_visible must be in [0, 1], got {st.polish_visible}")
        need(0 <= st.select_max_loops <= 1, f"{name}.select_max_loops must be in [0, 1], got {st.select_max_loops}")
        for k in ("stroke_min_gain", "stroke_max_turning", "texture_min_contrast"):
            need(getattr(st, k) >= 0, f"{name}.{k} must be >= 0 (every step of the final strokes raises F), "
                                      f"got {getattr(st, k)}")
    need(cfg.stage1.enabled or cfg.stage2.enabled, "at least one of stage1 / stage2 must be enabled")
    both = cfg.stage1.enabled and cfg.stage2.enabled
    need((2 if both else 1) <= cfg.run.n_curves <= 1000,
         f"run.n_curves (--curves) must be in [{2 if both else 1}, 1000], got {cfg.run.n_curves}")
    need(0 <= cfg.run.optimise_min <= 1000, f"run.optimise_min must be in [0, 1000], got {cfg.run.optimise_min}")
    validate_sections(cfg, need)
