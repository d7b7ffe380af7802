"""Keypoint detail refinement (paper §4.3, supplement "Detail Refinement").

The run's curves are frozen; ``curves_per_keypoint`` new curves per keypoint start in a local Gaussian
around it (first control point ~ N(k, sigma^2 I), then the authors' random walk with step sigma) and
are optimised with the stage-II losses of the run's encoder by the shared stage loop
(:func:`pipeline.optimize.loop.optimize_stage`), on the training views in which a keypoint is visible
(z-buffer test, :func:`pipeline.keypoints.maps.project_keypoints`) only, for ``iterations`` steps.

Locality (not in the paper, which relies on the short optimisation): a squared hinge pulls every sample
of a new curve that is further than ``radius`` from its own keypoint back (passed to the loop through
its 3D-attraction hook), and after the optimisation a curve still reaching beyond ``max_radius`` is
shrunk towards its keypoint (a homothety, so its shape is kept). With the line loss (no CLIP weights),
the targets and the curve render are also windowed around the visible keypoints: outside the window
neither counts, so lines elsewhere on the shape do not drag the new curves away. With CLIP the
paper's keypoint weight maps (eq. 3-5) do that job.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..checks import check_shape
from ..config.schema import Config
from ..errors import InputError
from ..geometry.curves import evaluate, random_walk_curves
from .settings import RefineConfig

__all__ = ["RefineResult", "refine_targets", "KeypointLocality", "WindowedLoss", "visible_views", "initial_curves",
           "shrink_to_radius", "refine_curves"]


@dataclass
class RefineResult:
    """Attributes:
        curves: (K * m, 4, 3) new curves, normalised frame, grouped by keypoint.
        owner: (K * m,) keypoint index of each new curve.
        views: training-view indices used.
        info: summary for ``refine.json`` / ``metrics.json``.
    """

    curves: torch.Tensor
    owner: np.ndarray
    views: list[int]
    info: dict = field(default_factory=dict)


class KeypointLocality:
    """Squared hinge ``mean(relu(|s - k_owner(s)| - radius)^2)`` over the samples of the new curves.

    Called by the stage loop as ``locality(samples (n, S, 3), frozen samples | None) -> scalar``.
    """

    def __init__(self, keypoints: torch.Tensor, owner: np.ndarray, radius: float) -> None:
        self.kp = torch.as_tensor(keypoints, dtype=torch.float32)
        self.owner = torch.as_tensor(np.asarray(owner), dtype=torch.long)
        self.radius = float(radius)

    def __call__(self, samples: torch.Tensor, frozen: torch.Tensor | None = None) -> torch.Tensor:
        if samples.shape[0] == len(self.owner):
            d = (samples - self.kp[self.owner][:, None, :]).norm(dim=-1)
        else:  # curves dropped by the loop: the nearest keypoint instead of the own one
            d = torch.cdist(samples.reshape(-1, 3), self.kp).min(dim=1).values
        return torch.relu(d - self.radius).pow(2).mean()


class WindowedLoss:
    """An image loss seen through per-view windows ``W`` (V, 1, R, R) in [0, 1]: ``loss(ink * W[views])``.

    The inner loss must have been built on targets windowed the same way (:func:`refine_curves`).
    """

    def __init__(self, inner, windows: torch.Tensor) -> None:
        self.inner = inner
        self.windows = windows
        self.uses_points = getattr(inner, "uses_points", False)

    def state_dict(self) -> dict:
        return self.inner.state_dict() if hasattr(self.inner, "state_dict") else {}

    def load_state_dict(self, d: dict) -> None:
        if hasattr(self.inner, "load_state_dict"):
            self.inner.load_state_dict(d)

    def __call__(self, ink: torch.Tensor, view_ids: torch.Tensor, uv: torch.Tensor | None = None):
        windowed = ink * self.windows[view_ids]
        return self.inner(windowed, view_ids, uv) if self.uses_points else self.inner(windowed, view_ids)


def visible_views(keypoints: torch.Tensor, renders) -> tuple[list[int], np.ndarray]:
    """Training views in which at least one keypoint is visible, and the (V, K) visibility.

    Raises:
        InputError: a keypoint is visible in no training view (inside the mesh, or hidden from all views).
    """
    from ..keypoints.maps import project_keypoints

    _, vis = project_keypoints(keypoints, renders.cameras, renders.depth)
    vis = vis.numpy()
    unseen = [i for i in range(vis.shape[1]) if not vis[:, i].any()]
    if unseen:
        raise InputError(f"keypoint(s) {', '.join(map(str, unseen))} are visible in no training view "
                         "(below the surface or hidden from every camera); move them onto the visible surface")
    return [int(v) for v in np.nonzero(vis.any(axis=1))[0]], vis


def initial_curves(keypoints: torch.Tensor, per_keypoint: int, sigma: float, seed: int
                   ) -> tuple[torch.Tensor, np.ndarray]:
    """``per_keypoint`` curves around each keypoint (K, 3): ((K * m, 4, 3) float32, (K * m,) owner)."""
    check_shape(keypoints, ["K", "3"], "keypoints", min_len=1)
    gen = torch.Generator().manual_seed(int(seed))
    owner = np.repeat(np.arange(len(keypoints)), int(per_keypoint))
    starts = keypoints.float()[torch.as_tensor(owner)]
    starts = starts + sigma * torch.randn(starts.shape, generator=gen)
    return random_walk_curves(starts, sigma, gen), owner


def shrink_to_radius(curves: torch.Tensor, centers: torch.Tensor, max_radius: float, samples: int = 64
                     ) -> tuple[torch.Tensor, int]:
    """Shrink each curve (n, 4, 3) towards its centre (n, 3) so that its samples lie within ``max_radius``.

    The control points are scaled about the centre (a homothety of the curve); returns the curves and
    how many were shrunk.
    """
    d = (evaluate(curves.double(), samples) - centers.double()[:, None, :]).norm(dim=-1).amax(dim=1)
    alpha = torch.where(d > float(max_radius) * (1 + 1e-6), float(max_radius) / d.clamp_min(1e-12), 1.0)
    out = centers.double()[:, None, :] + alpha[:, None, None] * (curves.double() - centers.double()[:, None, :])
    return out.float(), int((alpha < 1.0).sum())


def _subset(renders, views: list[int]):
    from ..render.targets import RenderSet

    pick = (lambda t: None if t is None else t[views])
    return RenderSet([renders.cameras[v] for v in views], pick(renders.freestyle), pick(renders.surface),
                     pick(renders.depth), pick(renders.freestyle_visible), pick(renders.albedo),
                     pick(renders.albedo_mask))


def _stage_config(cfg: Config, st: RefineConfig, n_views: int):
    """The run's stage-II settings for the refinement: no curve is ever dropped (each new
    curve keeps its keypoint), the 3D hook weight is the locality weight, the schedule fits the views."""
    s2 = cfg.stage2
    it = int(st.iterations)
    changes = dict(enabled=True, iterations=it, prune_length=0.0,
                   prune_patience=it + 1, min_length=min(s2.min_length, st.min_length),
                   views_per_iter=min(s2.views_per_iter, n_views), n_val_views=min(s2.n_val_views, n_views),
                   val_every=max(1, min(s2.val_every, max(it // 4, 1))),
                   checkpoint_every=max(1, min(s2.checkpoint_every, 25)), w_evidence=float(st.w_local))
    names = {f.name for f in fields(s2)}
    return replace(s2, **{k: v for k, v in changes.items() if k in names})


def refine_targets(cfg: Config, renders) -> torch.Tensor:
    """(V, 1, R, R) the weight-free refinement's lines: the Freestyle lines united with the texture lines of the
    albedo renders (a mesh with an appearance: its pattern, without the shading), else with the Canny edges of
    the lit surface renders."""
    from ..render.targets import render_texture_lines, stage2_line_targets, with_texture_lines

    r = cfg.render
    lines = render_texture_lines(renders, r) if renders.freestyle is not None else None
    if lines is not None:
        return with_texture_lines(renders.freestyle, lines)
    return stage2_line_targets(renders, sigma=r.canny_sigma, low=r.canny_low, high=r.canny_high)


def _loss(cfg: Config, st2, st: RefineConfig, encoder: str, renders, keypoints: torch.Tensor,
          frozen: torch.Tensor):
    """The stage-II image loss of ``encoder`` on ``renders`` (for the line loss: windowed around the
    keypoints, and only the target lines the frozen curves do not draw yet)."""
    from ..stages.optimize import image_loss

    run_cfg = replace(cfg, run=replace(cfg.run, encoder=encoder))
    if encoder != "lines":
        return image_loss(2, st2, run_cfg, renders, keypoints)
    from ..keypoints.maps import keypoint_weight_maps
    from ..losses.line import LineLoss
    sigma = st.window_sigma or st.radius / (2.0 * math.tan(math.radians(cfg.views.fov_deg) / 2) * cfg.views.radius)
    win = keypoint_weight_maps(keypoints, renders.cameras, renders.depth, sigma=sigma, base=0.0,
                               res=renders.res).clamp(max=1.0)
    targets = refine_targets(cfg, renders) * win
    if len(frozen) and st.residual_px > 0:  # lines already drawn (within residual_px) are no target
        from ..render.curves import render_curves

        drawn = render_curves(frozen, renders.cameras, width_at_512=cfg.render.line_width_at_512)
        k = 2 * int(math.ceil(st.residual_px)) + 1
        drawn = torch.nn.functional.max_pool2d((drawn > 0.3).float(), k, stride=1, padding=k // 2)
        targets = targets * (1.0 - drawn)
    inner = LineLoss(targets, levels=st2.pyramid_levels, w_pyramid=st2.w_pyramid, w_chamfer=st2.w_chamfer,
                     n_target_points=st2.chamfer_target_points, seed=cfg.run.seed + 3)
    return WindowedLoss(inner, win), {"requested": encoder, "encoder": "lines", "window_sigma": sigma}


def refine_curves(frozen: torch.Tensor, keypoints: torch.Tensor, renders, vertices: np.ndarray, faces: np.ndarray,
                  cfg: Config, encoder: str, settings: RefineConfig, *, checkpoint: Path | None = None,
                  signature: str = "", progress: Callable[[int, int, dict], None] | None = None) -> RefineResult:
    """Add ``settings.curves_per_keypoint`` curves around each keypoint, the ``frozen`` curves fixed.

    Args:
        frozen: (M, 4, 3) the run's curves, normalised frame.
        keypoints: (K, 3) normalised frame.
        renders: the run's training :class:`~pipeline.render.targets.RenderSet` (with depth).
        vertices, faces: the cleaned mesh (normalised) for the surface-adherence term.
        cfg: the run's config (its ``stage2`` section is the base of the optimisation).
        encoder: the encoder mode the run's stage II used (``lines``, ``clip``, ``clip-random``).
        settings: the refinement settings.
        checkpoint, signature: resumable state of the loop (see ``optimize_stage``).

    Raises:
        InputError: a keypoint is visible in no training view.
    """
    from ..geometry.distance import MeshDistance
    from ..geometry.sampling import sample_surface
    from ..optimize.loop import StageInputs, optimize_stage
    from ..raster import stroke_width_px

    check_shape(keypoints, ["K", "3"], "keypoints", min_len=1)
    views, vis = visible_views(keypoints, renders)
    sub = _subset(renders, views)
    init, owner = initial_curves(keypoints, settings.curves_per_keypoint, settings.init_sigma, cfg.run.seed + 31)
    st2 = _stage_config(cfg, settings, len(views))
    loss, info = _loss(cfg, st2, settings, encoder, sub, keypoints, frozen)
    inp = StageInputs(cameras=sub.cameras, loss=loss, init=init,
                      surface_points=sample_surface(vertices, faces, n=2000, seed=cfg.run.seed + 33),
                      mesh=MeshDistance(vertices, faces) if st2.w_adherence > 0 else None,
                      frozen=frozen.float() if len(frozen) else None,
                      width=stroke_width_px(sub.res, cfg.render.line_width_at_512),
                      evidence=KeypointLocality(keypoints, owner, settings.radius))
    res = optimize_stage(inp, st2, seed=cfg.run.seed + 3, checkpoint=checkpoint, signature=signature,
                         progress=progress, desc="refine")
    curves = res.curves
    if len(curves) != len(owner):  # cannot happen with prune_length 0; keep the owners honest anyway
        raise RuntimeError(f"the loop returned {len(curves)} curves for {len(owner)}")
    curves, shrunk = shrink_to_radius(curves, keypoints.float()[torch.as_tensor(owner)], settings.max_radius)
    info.update({"views": views, "n_views": len(views), "visible": vis[views].astype(int).tolist(),
                 "best_iter": res.best_iter, "best_val": res.best_val, "iterations": res.iterations,
                 "resumed_from": res.resumed_from, "optimize_seconds": round(res.seconds, 3), "shrunk": shrunk})
    return RefineResult(curves=curves, owner=owner, views=views, info=info)
