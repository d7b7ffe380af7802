"""The paper's naive-contours baseline (its Fig. 2): every view's visible contours lifted to 3D and aggregated,
no optimisation against the images. The aggregated points (all geometry evidence, whatever its stability) are
chained and each chain is split until a cubic Bézier passes within ``fit_tol`` of all its points, so the same
renderer and metrics apply; the point count is reported alongside."""

from __future__ import annotations

import numpy as np
import torch

from .chains import evidence_curves
from .stability import KIND_GEOMETRY

__all__ = ["contour_curves"]


def contour_curves(ev: dict, *, fit_tol: float = 0.01) -> tuple[torch.Tensor, int]:
    """(N, 4, 3) float32 curves through every chain of the aggregated contour points, and the point count."""
    n = int((np.asarray(ev["kind"]) == KIND_GEOMETRY).sum())
    curves = evidence_curves(ev, 1_000_000, kinds=[KIND_GEOMETRY], min_weight=0.0, nms_overlap=1.01,
                             min_length=0.0, fit_tol=fit_tol)
    return curves, n
