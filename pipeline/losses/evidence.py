"""3D attraction between curve samples and stable line evidence (``pipeline.evidence``), both directions.

* curve -> evidence: every curve sample is pulled onto its nearest evidence point (squared distance,
  weighted by that point's stability), so strokes stay on lines many views agree on;
* evidence -> curve: every evidence point pulls its nearest curve sample, weighted by stability, so stable
  lines that no curve draws yet attract one (recall). Samples of frozen curves count as drawing a line, so
  stage II is not pulled onto what stage I already drew.

Nearest neighbours are found without autograd (KD-tree for curve -> evidence, cdist for the other way); the
distance is then recomputed for the chosen pairs only, so the backward is O(samples) and finite at d = 0.
"""

from __future__ import annotations

import numpy as np
import torch

from ..checks import check_shape

__all__ = ["EvidenceAttraction"]


class EvidenceAttraction:
    """Args:
        points: (M, 3) evidence points (normalised frame).
        stability: (M,) in [0, 1].
        min_stability: points below it are ignored.
        max_points: the evidence -> curve direction uses at most this many points (a fixed seeded subset).
        seed: seeds that subset.
    """

    def __init__(self, points: np.ndarray, stability: np.ndarray, *, min_stability: float = 0.3,
                 max_points: int = 4096, seed: int = 0) -> None:
        check_shape(points, ["M", "3"], "points")
        keep = np.asarray(stability) >= min_stability
        p = np.asarray(points, dtype=np.float32)[keep]
        w = np.asarray(stability, dtype=np.float32)[keep]
        from scipy.spatial import cKDTree

        self.tree = cKDTree(p) if len(p) else None
        self.points = torch.from_numpy(p)
        self.weights = torch.from_numpy(w)
        rng = np.random.default_rng(seed)
        sub = rng.choice(len(p), max_points, replace=False) if len(p) > max_points else np.arange(len(p))
        self.sub_points, self.sub_weights = self.points[sub], self.weights[sub]

    def __len__(self) -> int:
        return len(self.points)

    def __call__(self, samples: torch.Tensor, frozen: torch.Tensor | None = None) -> torch.Tensor:
        """samples (n, S, 3) of the optimised curves, frozen (m, S', 3) or None -> scalar (squared units)."""
        x = samples.reshape(-1, 3)
        if self.tree is None or x.numel() == 0:
            return samples.sum() * 0.0
        _, idx = self.tree.query(x.detach().cpu().numpy())
        dev = x.device
        idx = torch.as_tensor(idx, dtype=torch.long)
        w = self.weights[idx].to(dev)
        c2e = (w * (x - self.points[idx].to(dev)).pow(2).sum(-1)).sum() / w.sum().clamp_min(1e-8)
        q, qw = self.sub_points.to(dev), self.sub_weights.to(dev)
        with torch.no_grad():
            d_new = torch.cdist(q, x.detach())
            nn_idx = d_new.argmin(dim=1)
            need = torch.ones(len(q), dtype=torch.bool, device=dev)
            if frozen is not None and frozen.numel():
                d_frozen = torch.cdist(q, frozen.reshape(-1, 3).detach()).min(dim=1).values
                need = d_new.min(dim=1).values < d_frozen   # already drawn by a frozen curve: no pull
        if need.any():
            d2 = (q[need] - x[nn_idx[need]]).pow(2).sum(-1)
            e2c = (qw[need] * d2).sum() / qw.sum().clamp_min(1e-8)
        else:
            e2c = x.sum() * 0.0
        return c2e + e2c
