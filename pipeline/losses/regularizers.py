"""Regularisers of the curves: the view (NDC) term of eq. 7, a length prior, a bending prior, a fold prior and a
3D coverage term."""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = ["ndc_loss", "length_prior", "bending_prior", "fold_prior", "coverage_term", "nearest_sq_dist"]


def nearest_sq_dist(points: torch.Tensor, samples: torch.Tensor) -> torch.Tensor:
    """(P,) squared distance from each of ``points`` (P, D) to its nearest of ``samples`` (M, D), differentiable.

    The nearest sample is found without autograd (a k-d tree on the CPU, cdist on a GPU); the distance is then
    recomputed for those pairs only, so the backward is O(P) (the backward of a cdist over all pairs costs more
    than everything else of a polish step) and finite at distance 0. The values and gradient of
    ``cdist(points, samples).amin(1) ** 2``, computed exactly (cdist's matrix form rounds near pairs).
    """
    with torch.no_grad():
        if samples.device.type == "cpu":
            from scipy.spatial import cKDTree

            idx = torch.from_numpy(cKDTree(samples.detach().double().numpy()).query(
                points.detach().double().numpy())[1])
        else:
            idx = torch.cdist(points.detach(), samples.detach()).argmin(dim=1)
    return (points - samples[idx]).pow(2).sum(-1)


def ndc_loss(uv: torch.Tensor, res: int, reduction: str = "mean") -> torch.Tensor:
    """View regulariser (paper eq. 7): ReLU(p - 1) + ReLU(-p) for normalised image coordinates.

    Args:
        uv: (..., 2) pixel coordinates.
        res: image side.

    Returns:
        scalar: the per-point penalty (summed over the two coordinates) reduced over points by ``reduction``:
        ``"sum"`` as in eq. 7 and the authors' code, or ``"mean"``, which keeps the weight independent of
        the number of samples.
    """
    p = uv / float(res)
    per_point = (F.relu(p - 1.0) + F.relu(-p)).sum(dim=-1)
    if reduction == "sum":
        return per_point.sum()
    if reduction != "mean":
        raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}")
    return per_point.mean()


def length_prior(curve_lengths: torch.Tensor, min_length: float) -> torch.Tensor:
    """Mean ``ReLU(min_length - length)`` over curves: keeps curves from collapsing to dots."""
    return F.relu(min_length - curve_lengths).mean()


def bending_prior(curves: torch.Tensor) -> torch.Tensor:
    """Mean squared second difference of the control polygon, (N, 4, 3) -> scalar (normalised units^2).

    Zero for control points evenly spaced on a line; large for hooks and loops.
    """
    d2 = curves[:, :-2] - 2.0 * curves[:, 1:-1] + curves[:, 2:]
    return d2.pow(2).sum(-1).mean()


def fold_prior(curves: torch.Tensor, max_ratio: float = 1.8, eps: float = 1e-8) -> torch.Tensor:
    """Prior against hooks and loops on the control polygon, (N, 4, 3) -> scalar.

    Two terms, averaged over curves: ``relu(-cos)`` of the angle between consecutive control legs (a leg may
    turn by at most 90 degrees for free) and ``relu(polygon length - max_ratio * chord)`` (the control
    polygon may be at most ``max_ratio`` times as long as the chord P0-P3, normalised units). A cubic whose
    polygon satisfies both cannot fold back on itself; a straight or gently bent stroke costs nothing.
    """
    legs = curves[:, 1:] - curves[:, :-1]                               # (N, 3, 3)
    n = legs.norm(dim=-1)                                               # (N, 3)
    cos = (legs[:, :-1] * legs[:, 1:]).sum(-1) / (n[:, :-1] * n[:, 1:] + eps)
    turn = F.relu(-cos).sum(-1)
    chord = (curves[:, 3] - curves[:, 0]).norm(dim=-1)
    stretch = F.relu(n.sum(-1) - float(max_ratio) * chord)
    return (turn + stretch).mean()


def coverage_term(surface: torch.Tensor, samples: torch.Tensor, cap: float = 0.25) -> torch.Tensor:
    """Mean over surface points of the squared distance to the nearest curve sample, capped at ``cap``^2.

    The differentiable form of the coverage metric (shared/notes/metrics.md, one-directional chamfer from
    the surface to the curves): its gradient pulls, for every surface point, the one nearest curve sample
    towards it, so curves spread over undrawn parts instead of piling onto one line.

    Args:
        surface: (P, 3) surface samples (normalised frame, no gradient needed).
        samples: (N, 3) curve samples (live curves with gradient, frozen ones without).
        cap: distance beyond which a point pulls no more (units of the normalised frame).

    Returns:
        scalar, squared normalised units.
    """
    d2 = nearest_sq_dist(surface.to(samples.dtype), samples)
    return d2.clamp(max=float(cap) ** 2).mean()
