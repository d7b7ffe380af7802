"""Keypoints seen from the training views: projection with visibility, and the weight images of eq. 3."""

from __future__ import annotations

from typing import Sequence

import torch

from ..geometry.cameras import Camera, project

__all__ = ["project_keypoints", "keypoint_weight_maps"]


def project_keypoints(keypoints: torch.Tensor, cameras: Sequence[Camera], depths: torch.Tensor | None = None,
                      *, depth_tol: float = 0.02) -> tuple[torch.Tensor, torch.Tensor]:
    """Project keypoints into each view and decide which are visible.

    A keypoint is visible in a view when it is in front of the camera, inside the image, and (with
    ``depths``) not occluded: its planar depth is at most the surface depth at its pixel plus
    ``depth_tol`` (normalised units). Background (``inf``) never occludes.

    Args:
        keypoints: (K, 3) normalised frame.
        cameras: N cameras (sharing res and fov).
        depths: (N, Hd, Wd) planar depth maps of the same views (any resolution), or None.

    Returns:
        ``(p, visible)``: p (N, K, 2) in normalised image units [0, 1] (x = column / res,
        y = row / res, row 0 at the top), visible (N, K) bool.
    """
    N = len(cameras)
    kp = torch.as_tensor(keypoints, dtype=torch.float32).reshape(-1, 3)
    uv, z = project(kp.double(), cameras)  # (N, K, 2), (N, K)
    res = float(cameras[0].res)
    p = (uv / res).float()
    vis = (z > 1e-6) & (p >= 0).all(-1) & (p < 1).all(-1)
    if depths is not None and kp.shape[0] > 0:
        d = torch.as_tensor(depths)
        if d.ndim != 3 or d.shape[0] != N:
            raise ValueError(f"depths must be (N={N}, H, W), got {tuple(d.shape)}")
        Hd, Wd = d.shape[1:]
        col = (p[..., 0] * Wd).floor().long().clamp(0, Wd - 1)
        row = (p[..., 1] * Hd).floor().long().clamp(0, Hd - 1)
        surf = d.double()[torch.arange(N)[:, None], row, col]  # (N, K)
        vis = vis & ~(z > surf + float(depth_tol))
    return p, vis


def keypoint_weight_maps(keypoints: torch.Tensor | None, cameras: Sequence[Camera], depths: torch.Tensor | None,
                         *, sigma: float = 0.1, base: float = 1.0, res: int, depth_tol: float = 0.02
                         ) -> torch.Tensor:
    """Weight images of eq. 3: ``base + sum_p exp(-|x - p|^2 / (2 sigma^2))`` over visible keypoints.

    ``x`` runs over the pixel centres of a ``res`` x ``res`` grid in normalised units
    (``((j + 0.5) / res, (i + 0.5) / res)``), ``p`` over the keypoints visible in the view
    (:func:`project_keypoints`; occluded or out-of-image ones contribute nothing).

    Returns:
        (N, 1, res, res) float32; constant ``base`` without keypoints.
    """
    N = len(cameras)
    res = int(res)
    out = torch.full((N, 1, res, res), float(base), dtype=torch.float32)
    if keypoints is None or torch.as_tensor(keypoints).numel() == 0:
        return out
    if not (sigma > 0):
        raise ValueError(f"sigma must be > 0, got {sigma}")
    p, vis = project_keypoints(keypoints, cameras, depths, depth_tol=depth_tol)
    c = (torch.arange(res, dtype=torch.float32) + 0.5) / res
    dx2 = (c.view(1, 1, res) - p[..., 0:1]) ** 2  # (N, K, res) over columns
    dy2 = (c.view(1, 1, res) - p[..., 1:2]) ** 2  # (N, K, res) over rows
    s2 = 2.0 * float(sigma) ** 2
    gx = torch.exp(-dx2 / s2) * vis[..., None]
    gy = torch.exp(-dy2 / s2)
    out[:, 0] += torch.einsum("nki,nkj->nij", gy, gx)  # separable Gaussian: rows i, columns j
    return out

