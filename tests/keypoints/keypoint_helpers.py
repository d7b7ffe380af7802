"""A textured sphere and its renders by ray casting (open3d): surface colours and planar depth maps in
the project's camera convention, without Blender, for the keypoint tests."""

from __future__ import annotations

import numpy as np
import torch
import trimesh

from pipeline.geometry.cameras import Camera
from pipeline.geometry.distance import raycasting_scene

RED, BLUE = (0.9, 0.1, 0.1), (0.1, 0.2, 0.9)
CAP_V = 0.7  # texture rows with v > CAP_V (the top cap of the sphere) are red, the rest blue


def two_colour_sphere(subdivisions: int = 3):
    """(V, F, uv, texture (64, 64, 3) float in [0, 1], region (V,) bool = in the red cap)."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.9)
    V, F = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
    u = np.arctan2(V[:, 2], V[:, 0]) / (2 * np.pi) + 0.5
    v = 1.0 - np.arccos(np.clip(V[:, 1] / 0.9, -1, 1)) / np.pi  # v = 1 at the north pole (OBJ: v up)
    tex = np.zeros((64, 64, 3))
    rows_v = 1.0 - (np.arange(64) + 0.5) / 64  # image row 0 is v = 1
    tex[rows_v > CAP_V] = RED
    tex[rows_v <= CAP_V] = BLUE
    return V, F, np.stack([u, v], axis=1), tex, v > CAP_V


def texture_lookup(tex: np.ndarray, uv: np.ndarray) -> np.ndarray:
    H, W = tex.shape[:2]
    col = np.clip((uv[:, 0] % 1.0 * W).astype(int), 0, W - 1)
    row = np.clip(((1.0 - uv[:, 1]) * H).astype(int), 0, H - 1)
    return tex[row, col]


def raycast_views(V, F, uv, tex, cameras: list[Camera]) -> tuple[torch.Tensor, torch.Tensor]:
    """(rgb (N, 3, R, R) white background, depth (N, R, R) planar, inf = background)."""
    scene = raycasting_scene(V, F)
    import open3d as o3d

    rgbs, depths = [], []
    for cam in cameras:
        R, f = cam.res, cam.focal_px
        i, j = np.meshgrid(np.arange(R), np.arange(R), indexing="ij")
        d = np.stack([(j + 0.5 - R / 2) / f, -(i + 0.5 - R / 2) / f, -np.ones_like(j, dtype=float)], -1).reshape(-1, 3)
        c2w = cam.cam_to_world()
        dirs = d @ c2w[:3, :3].T
        rays = np.concatenate([np.broadcast_to(c2w[:3, 3], dirs.shape), dirs], 1).astype(np.float32)
        ans = scene.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy().astype(np.float64)
        hit = np.isfinite(t)
        prim = ans["primitive_ids"].numpy()[hit].astype(np.int64)
        b = ans["primitive_uvs"].numpy()[hit].astype(np.float64)
        w = np.stack([1 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], 1)
        uvh = (uv[F[prim]] * w[..., None]).sum(1)
        img = np.ones((R * R, 3))
        img[hit] = texture_lookup(tex, uvh)
        rgbs.append(img.reshape(R, R, 3).transpose(2, 0, 1))
        depths.append(np.where(hit, t, np.inf).reshape(R, R))  # |d_z| = 1: t is the planar depth
    return torch.tensor(np.stack(rgbs), dtype=torch.float32), torch.tensor(np.stack(depths), dtype=torch.float32)
