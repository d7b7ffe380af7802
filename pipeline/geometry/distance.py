"""Distance to the mesh: how far curve points are from the surface (the adherence term).

Until a neural SDF lands, the adherence term uses the *exact* unsigned distance to the triangle mesh
(open3d's BVH closest-point query, ~1 us per point) with its analytic gradient
``d|p - c(p)| / dp = (p - c(p)) / |p - c(p)|`` (c = closest surface point). It works for open
meshes too (the paper uses an unsigned field for shapes with boundaries).
"""

from __future__ import annotations

import numpy as np
import torch

from ..checks import check_shape
from .sampling import as_mesh_arrays

__all__ = ["MeshDistance", "unsigned_distance", "raycasting_scene"]


def raycasting_scene(vertices, faces):
    """An open3d ``RaycastingScene`` holding the triangle mesh (BVH for distances and ray casts)."""
    import open3d as o3d

    v, f = as_mesh_arrays(vertices, faces)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(v, dtype=np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(f, dtype=np.uint32)))
    return scene


class MeshDistance:
    """Unsigned distance to a triangle mesh.

    Args:
        vertices: (V, 3) float positions (normalised frame).
        faces: (F, 3) int triangle indices.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        import open3d as o3d

        self._o3d = o3d
        self._scene = raycasting_scene(vertices, faces)

    def closest(self, points: np.ndarray) -> np.ndarray:
        """(P, 3) query points -> (P, 3) closest surface points."""
        q = self._o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3))
        return self._scene.compute_closest_points(q)["points"].numpy().reshape(np.shape(points))

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(P, 3) -> (P,) unsigned distances (no gradient)."""
        q = self._o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3))
        return self._scene.compute_distance(q).numpy()

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        """Differentiable unsigned distance: points (..., 3) -> (...)."""
        return unsigned_distance(points, self)


class _UnsignedDistance(torch.autograd.Function):
    @staticmethod
    def forward(ctx, points: torch.Tensor, mesh: MeshDistance) -> torch.Tensor:  # type: ignore[override]
        p = points.detach().cpu().numpy().reshape(-1, 3)
        c = mesh.closest(p).astype(np.float64)
        diff = p.astype(np.float64) - c
        d = np.linalg.norm(diff, axis=1)
        # Unit direction away from the surface; zero on the surface (subgradient 0 there).
        safe = np.where(d > 1e-9, d, 1.0)
        direction = np.where(d[:, None] > 1e-9, diff / safe[:, None], 0.0)
        ctx.save_for_backward(torch.as_tensor(direction, dtype=points.dtype, device=points.device))
        return torch.as_tensor(d, dtype=points.dtype, device=points.device).reshape(points.shape[:-1])

    @staticmethod
    def backward(ctx, grad: torch.Tensor):  # type: ignore[override]
        (direction,) = ctx.saved_tensors
        g = grad.reshape(-1, 1) * direction
        return g.reshape(*grad.shape, 3), None


def unsigned_distance(points: torch.Tensor, mesh: MeshDistance) -> torch.Tensor:
    """Unsigned distance from ``points`` (..., 3) to ``mesh`` with its analytic gradient: (...)."""
    check_shape(points, ["*", "3"], "points")
    return _UnsignedDistance.apply(points, mesh)
