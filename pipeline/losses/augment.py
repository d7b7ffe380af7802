"""Paired augmentations of the CLIP losses: RandomPerspective then RandomResizedCrop as one warp.

The parameters are drawn from a seeded ``torch.Generator`` (continuous versions of torchvision's
distributions) and applied as ONE ``grid_sample`` warp (perspective homography composed with the crop) to
the curve render, the target and the weight map alike, so they stay aligned; the warp is differentiable
w.r.t. the curve render.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

__all__ = ["PERSPECTIVE_DISTORTION", "CROP_SCALE", "sample_aug_params", "aug_grid", "warp", "resize"]

PERSPECTIVE_DISTORTION = 0.5
CROP_SCALE = 0.8


def sample_aug_params(n: int, generator: torch.Generator, *, distortion: float = PERSPECTIVE_DISTORTION,
                      crop_scale: float = CROP_SCALE) -> torch.Tensor:
    """(n, 10) augmentation parameters in normalised image units.

    Columns 0..7: the perspective's inward corner displacements (TL, TR, BR, BL; x then y), each
    uniform in [0, distortion / 2] of the side (torchvision: up to ``distortion * side / 2``).
    Columns 8..9: the crop's top-left corner, uniform in [0, 1 - sqrt(crop_scale)] (a square crop
    of area ``crop_scale``, ratio 1).
    """
    u = torch.rand(int(n), 10, generator=generator, dtype=torch.float64)
    side = math.sqrt(crop_scale)
    scale = torch.tensor([0.5 * distortion] * 8 + [1.0 - side] * 2, dtype=torch.float64)
    return (u * scale).float()


_CORNERS = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]], dtype=torch.float64)
_INWARD = torch.tensor([[1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0], [1.0, -1.0]], dtype=torch.float64)


def _homography(src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
    """(M, 3, 3) homographies mapping the 4 points ``src`` (M, 4, 2) onto ``dst`` (M, 4, 2)."""
    M = src.shape[0]
    x, y = src[..., 0], src[..., 1]
    X, Y = dst[..., 0], dst[..., 1]
    one, zero = torch.ones_like(x), torch.zeros_like(x)
    rows_x = torch.stack([x, y, one, zero, zero, zero, -x * X, -y * X], dim=-1)
    rows_y = torch.stack([zero, zero, zero, x, y, one, -x * Y, -y * Y], dim=-1)
    A = torch.cat([rows_x, rows_y], dim=1)  # (M, 8, 8)
    b = torch.cat([X, Y], dim=1)  # (M, 8)
    h = torch.linalg.solve(A, b)
    return torch.cat([h, torch.ones(M, 1, dtype=h.dtype, device=h.device)], dim=1).view(M, 3, 3)


def aug_grid(params: torch.Tensor, out_res: int, *, crop_scale: float = CROP_SCALE) -> torch.Tensor:
    """Sampling grid (M, out_res, out_res, 2) for ``F.grid_sample(..., align_corners=False)``.

    Output pixel centre ``o`` in [0, 1]^2 -> crop ``c = offset + sqrt(crop_scale) * o`` in the
    perspective-warped image -> source point ``H(c)``, with ``H`` the homography that maps the
    displaced corners back to the image corners (the inverse of the forward perspective warp).
    """
    params = params.to(torch.float64)
    dev = params.device  # computed where the parameters are (the loss's device)
    M = params.shape[0]
    corners = _CORNERS.to(dev)
    end = corners + params[:, :8].view(M, 4, 2) * _INWARD.to(dev)
    H = _homography(end, corners.expand(M, 4, 2))
    side = math.sqrt(crop_scale)
    o = (torch.arange(out_res, dtype=torch.float64, device=dev) + 0.5) / out_res
    cy, cx = torch.meshgrid(o, o, indexing="ij")
    c = torch.stack([cx, cy, torch.ones_like(cx)], dim=-1).view(1, -1, 3).expand(M, -1, 3).clone()
    c[..., :2] = params[:, None, 8:10] + side * c[..., :2]
    q = c @ H.transpose(1, 2)
    p = q[..., :2] / q[..., 2:3]
    return (2.0 * p - 1.0).view(M, out_res, out_res, 2).float()


def warp(images: torch.Tensor, grid: torch.Tensor, fill: float = 0.0) -> torch.Tensor:
    """Bilinear warp of (M, C, H, W) by a grid of :func:`aug_grid`; outside the image -> ``fill``."""
    grid = grid.to(images.dtype)
    if fill == 0.0:
        return F.grid_sample(images, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return F.grid_sample(images - fill, grid, mode="bilinear", padding_mode="zeros", align_corners=False) + fill


def resize(x: torch.Tensor, res: int) -> torch.Tensor:
    if tuple(x.shape[-2:]) == (res, res):
        return x
    return F.interpolate(x, size=(res, res), mode="bilinear", align_corners=False, antialias=True)

