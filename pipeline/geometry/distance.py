"""Distance to the mesh: how far curve points are from the surface (the adherence term).

Two backends behind one call, ``distance(points (..., 3)) -> (...)`` unsigned and differentiable
(``sdf.backend``; :func:`resolve_backend`):

* ``exact`` (:class:`MeshDistance`): the exact distance to the triangle mesh (open3d's BVH closest-point
  query, ~1 us per point, a host round trip) with its analytic gradient
  ``d|p - c(p)| / dp = (p - c(p)) / |p - c(p)|`` (c = closest surface point);
* ``neural`` (:class:`NeuralDistance`): ``|Phi(p)|`` of the fitted SDF (:mod:`pipeline.models.sdf`), on the
  run's device, gradient by autograd.

Signed or unsigned (:func:`distance_kind`): a mesh whose vertices, *welded by position* (texture seams split
them), leave no boundary or non-manifold edge is closed and gets a signed field (negative inside); any
other gets an unsigned one (the paper: "Unsigned Distance Field in the case of shapes with boundaries").
"""

from __future__ import annotations

import numpy as np
import torch

from ..checks import check_shape
from .sampling import as_mesh_arrays

__all__ = ["MeshDistance", "NeuralDistance", "unsigned_distance", "signed_distance", "raycasting_scene",
           "weld_by_position", "distance_kind", "resolve_backend", "BACKENDS"]

BACKENDS = ("auto", "exact", "neural")


def raycasting_scene(vertices, faces):
    """An open3d ``RaycastingScene`` holding the triangle mesh (BVH for distances and ray casts)."""
    import open3d as o3d

    v, f = as_mesh_arrays(vertices, faces)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(v, dtype=np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(f, dtype=np.uint32)))
    return scene


def weld_by_position(vertices, faces) -> tuple[np.ndarray, np.ndarray]:
    """(unique positions (W, 3), faces re-indexed onto them (F, 3)): vertices at the same position merged."""
    v, f = as_mesh_arrays(vertices, faces)
    uniq, inv = np.unique(v, axis=0, return_inverse=True)
    return uniq, inv.reshape(-1)[f]


def distance_kind(vertices, faces) -> tuple[str, dict]:
    """``("signed" | "unsigned", counts)``: signed when the mesh welded by position has no boundary and no
    non-manifold edge. ``counts``: welded_vertices, boundary_edges, non_manifold_edges (after welding)."""
    from ..mesh.topology import topology_stats

    vw, fw = weld_by_position(vertices, faces)
    st = topology_stats(len(vw), fw)
    info = {"welded_vertices": int(len(vw)), "boundary_edges": st["boundary_edges"],
            "non_manifold_edges": st["non_manifold_edges"]}
    closed = st["boundary_edges"] == 0 and st["non_manifold_edges"] == 0
    return ("signed" if closed else "unsigned"), info


def resolve_backend(backend: str, device) -> str:
    """``auto | exact | neural`` -> the backend used: auto = exact on the CPU, neural on CUDA."""
    if backend not in BACKENDS:
        raise ValueError(f"sdf backend must be one of {BACKENDS}, got {backend!r}")
    if backend != "auto":
        return backend
    return "neural" if torch.device(device).type == "cuda" else "exact"


class MeshDistance:
    """Exact distance to a triangle mesh; calling it gives the differentiable unsigned distance.

    Args:
        vertices: (V, 3) float positions (normalised frame).
        faces: (F, 3) int triangle indices.
        kind: ``"signed"``, ``"unsigned"`` or None (decided by :func:`distance_kind` when first asked):
            what :meth:`field` returns.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, kind: str | None = None) -> None:
        import open3d as o3d

        if kind not in (None, "signed", "unsigned"):
            raise ValueError(f"kind must be signed, unsigned or None, got {kind!r}")
        self._o3d = o3d
        self._mesh = (vertices, faces)
        self._kind = kind
        self.kind_info: dict = {}
        self._scene = raycasting_scene(vertices, faces)

    @property
    def kind(self) -> str:
        """``"signed"`` for a mesh closed after welding by position, else ``"unsigned"``."""
        if self._kind is None:
            self._kind, self.kind_info = distance_kind(*self._mesh)
        return self._kind

    def signed(self, points: np.ndarray) -> np.ndarray:
        """(P, 3) -> (P,) signed distances, negative inside (ray parity, 3 rays; no gradient)."""
        q = self._o3d.core.Tensor(np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3))
        return self._scene.compute_signed_distance(q, nsamples=3).numpy()

    def field(self, points: np.ndarray) -> np.ndarray:
        """The distance field of :attr:`kind` at (P, 3) points: signed or unsigned (P,) (no gradient)."""
        return self.signed(points) if self.kind == "signed" else self.distance(points)

    def sdf(self, points: torch.Tensor) -> torch.Tensor:
        """Differentiable signed distance (closed meshes): points (..., 3) -> (...)."""
        return signed_distance(points, self)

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
    def forward(ctx, points: torch.Tensor, mesh: MeshDistance, signed: bool = False) -> torch.Tensor:  # type: ignore[override]
        p = points.detach().cpu().numpy().reshape(-1, 3)
        c = mesh.closest(p).astype(np.float64)
        diff = p.astype(np.float64) - c
        d = np.linalg.norm(diff, axis=1)
        # Unit direction away from the surface; zero on the surface (subgradient 0 there).
        safe = np.where(d > 1e-9, d, 1.0)
        direction = np.where(d[:, None] > 1e-9, diff / safe[:, None], 0.0)
        if signed:  # d = s |p - c|, grad = s (p - c) / |p - c| (points outwards on both sides)
            s = np.where(mesh.signed(p) < 0, -1.0, 1.0)
            d, direction = d * s, direction * s[:, None]
        ctx.save_for_backward(torch.as_tensor(direction, dtype=points.dtype, device=points.device))
        return torch.as_tensor(d, dtype=points.dtype, device=points.device).reshape(points.shape[:-1])

    @staticmethod
    def backward(ctx, grad: torch.Tensor):  # type: ignore[override]
        (direction,) = ctx.saved_tensors
        g = grad.reshape(-1, 1) * direction
        return g.reshape(*grad.shape, 3), None, None


def unsigned_distance(points: torch.Tensor, mesh: MeshDistance) -> torch.Tensor:
    """Unsigned distance from ``points`` (..., 3) to ``mesh`` with its analytic gradient: (...)."""
    check_shape(points, ["*", "3"], "points")
    return _UnsignedDistance.apply(points, mesh)


def signed_distance(points: torch.Tensor, mesh: MeshDistance) -> torch.Tensor:
    """Signed distance (negative inside a closed mesh) with its analytic gradient: (..., 3) -> (...)."""
    check_shape(points, ["*", "3"], "points")
    return _UnsignedDistance.apply(points, mesh, True)


class NeuralDistance:
    """The fitted SDF as the adherence distance: ``|Phi(p)|``, same call as :class:`MeshDistance`.

    Args:
        model: a :class:`pipeline.models.sdf.SDFNet` (frozen), on the device the points will be on.
    """

    def __init__(self, model) -> None:
        self.model = model
        self.kind = model.kind

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        """Differentiable unsigned distance: points (..., 3) -> (...), on the points' device and dtype."""
        check_shape(points, ["*", "3"], "points")
        dev = next(self.model.parameters()).device
        return self.model(points.to(device=dev, dtype=torch.float32)).abs().to(points.dtype)

    def field(self, points: np.ndarray) -> np.ndarray:
        """Phi at (P, 3) points (signed or unsigned, as fitted): (P,) numpy, no gradient."""
        from ..models.sdf import predict

        return predict(self.model, np.asarray(points, dtype=np.float32).reshape(-1, 3),
                       next(self.model.parameters()).device)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(P, 3) -> (P,) ``|Phi|`` (no gradient)."""
        return np.abs(self.field(points))
