"""Settings of the applications: curve-handle deformation and keypoint refinement.

Lengths are in the normalised frame (unit sphere). Each dataclass is written like a section of
:class:`pipeline.config.schema.Config` (a docstring under every field) so that it can be mounted there
as ``[deform]`` / ``[refine]``; until then :func:`deform_config` / :func:`refine_config` fall back to these
defaults and the luigi tasks take the main knobs as parameters.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from ..errors import ConfigError

__all__ = ["DeformConfig", "RefineConfig", "deform_config", "refine_config"]


@dataclass
class DeformConfig:
    """Curve-handle deformation (paper supplement): vertex weights to points sampled on all curves."""

    tau: float = 0.005
    """softmax temperature of the skinning weights, in squared normalised units: w ~ exp(-|v - p|^2 / tau)"""
    top_k: int = 16
    """sampled curve points per vertex that get a weight (the softmax runs over these)"""
    samples_per_curve: int = 32
    """points sampled on each curve (uniform in t) as skinning handles"""

    def validate(self) -> "DeformConfig":
        if not (math.isfinite(self.tau) and self.tau > 0):
            raise ConfigError(f"deform.tau must be a positive number, got {self.tau}")
        if int(self.top_k) < 1:
            raise ConfigError(f"deform.top_k must be >= 1, got {self.top_k}")
        if int(self.samples_per_curve) < 2:
            raise ConfigError(f"deform.samples_per_curve must be >= 2, got {self.samples_per_curve}")
        return self


@dataclass
class RefineConfig:
    """Keypoint detail refinement (paper §4.3 and supplement): new curves around keypoints, the rest frozen."""

    curves_per_keypoint: int = 6
    """curves added around each keypoint (paper: 6)"""
    iterations: int = 100
    """optimisation steps (paper: 100)"""
    init_sigma: float = 0.03
    """standard deviation of the local Gaussian: the first control point around the keypoint and each
    step of the random walk to the next ones"""
    radius: float = 0.1
    """curve samples further than this from their keypoint are pulled back (squared hinge)"""
    max_radius: float = 0.14
    """hard bound: a curve reaching further is shrunk towards its keypoint after the optimisation"""
    w_local: float = 1000.0
    """weight of the squared hinge that keeps each curve near its keypoint"""
    min_length: float = 0.06
    """length prior of the new curves (replaces the stage's min_length, which is sized for whole-shape curves)"""
    residual_px: float = 3.0
    """line loss only: target line pixels within this many pixels of a frozen curve are no target (the
    new curves draw the detail the run's curves miss); 0 = every target line"""
    window_sigma: float = 0.0
    """line loss only: sigma (image units) of the window around the visible keypoints outside which
    neither targets nor curves count; 0 = derived from ``radius`` and the camera"""

    def validate(self) -> "RefineConfig":
        if int(self.curves_per_keypoint) < 1:
            raise ConfigError(f"refine.curves_per_keypoint must be >= 1, got {self.curves_per_keypoint}")
        if int(self.iterations) < 0:
            raise ConfigError(f"refine.iterations must be >= 0, got {self.iterations}")
        for name in ("init_sigma", "radius", "max_radius"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"refine.{name} must be a positive number, got {v}")
        if self.max_radius < self.radius:
            raise ConfigError(f"refine.max_radius ({self.max_radius}) must be >= refine.radius ({self.radius})")
        return self


def deform_config(cfg=None, **overrides) -> DeformConfig:
    """The run's ``deform`` section (or the defaults) with ``overrides`` (None values are ignored)."""
    base = getattr(cfg, "deform", None) or DeformConfig()
    return replace(base, **{k: v for k, v in overrides.items() if v is not None}).validate()


def refine_config(cfg=None, **overrides) -> RefineConfig:
    """The run's ``refine`` section (or the defaults) with ``overrides`` (None values are ignored)."""
    base = getattr(cfg, "refine", None) or RefineConfig()
    return replace(base, **{k: v for k, v in overrides.items() if v is not None}).validate()
