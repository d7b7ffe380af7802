"""The one camera convention of the project.

World frame
    The *normalised* mesh frame: y-up (as in OBJ files), mesh translated by the centre of its
    axis-aligned bounding box and divided by its largest vertex norm, so it fits the unit sphere.

Camera
    A perspective pinhole looking at the origin from ``radius`` (default 2.2) at elevation ``elev``
    and azimuth ``azim`` (degrees)::

        eye = (r cos e cos a,  r sin e,  r cos e sin a)

    The camera frame is OpenGL's: x right, y up, the camera looks down its own -z axis. The
    vertical field of view is ``fov_deg`` (default 60); images are square, ``res`` x ``res``.

Pixels
    ``u`` is the column coordinate (to the right), ``v`` the row coordinate (down, row 0 is the top
    of the image). Pixel (row i, col j) covers ``[j, j+1] x [i, i+1]``; its centre is
    ``(j + 0.5, i + 0.5)``. Depth is *planar* depth along the viewing axis (``-z_cam``), the same
    quantity as Blender's Z pass.

The Blender scripts build their camera from :func:`Camera.cam_to_world` of this module (the mesh is
given to Blender in the same world frame), so both sides agree by construction; a test checks it.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

__all__ = [
    "Camera",
    "look_at_cam_to_world",
    "make_camera",
    "view_grid",
    "novel_views",
    "project",
    "project_points",
    "normalization",
    "apply_normalization",
]


def normalization(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """Unit-sphere normalisation of a point set.

    Args:
        vertices: (V, 3) positions in original units.

    Returns:
        ``(center, scale)``: bbox centre (3,) and the largest vertex norm after centring, so that
        ``normalized = (v - center) / scale`` and ``original = normalized * scale + center``.
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"vertices must be (V, 3) with V > 0, got {v.shape}")
    center = 0.5 * (v.min(axis=0) + v.max(axis=0))
    scale = float(np.linalg.norm(v - center, axis=1).max())
    if not np.isfinite(scale) or scale <= 0:
        raise ValueError("geometry has zero extent")
    return center, scale


def apply_normalization(vertices: np.ndarray, center: np.ndarray, scale: float) -> np.ndarray:
    """(V, 3) original coordinates -> (V, 3) normalised coordinates."""
    return (np.asarray(vertices, dtype=np.float64) - np.asarray(center)) / float(scale)


def look_at_cam_to_world(eye: Sequence[float], target: Sequence[float] = (0.0, 0.0, 0.0),
                         up: Sequence[float] = (0.0, 1.0, 0.0)) -> np.ndarray:
    """4x4 camera-to-world matrix of an OpenGL camera (looks down -z, y up) at ``eye``.

    Columns 0..2 are the camera's x (right), y (up) and z (backward) axes in world coordinates,
    column 3 the camera position.
    """
    eye = np.asarray(eye, dtype=np.float64)
    fwd = np.asarray(target, dtype=np.float64) - eye
    fwd /= np.linalg.norm(fwd)
    up = np.asarray(up, dtype=np.float64)
    right = np.cross(fwd, up)
    if np.linalg.norm(right) < 1e-9:  # looking straight along up: pick any perpendicular
        right = np.cross(fwd, np.array([0.0, 0.0, 1.0]))
    right /= np.linalg.norm(right)
    true_up = np.cross(right, fwd)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, true_up, -fwd, eye
    return m


@dataclass(frozen=True)
class Camera:
    """A square perspective camera in the project convention (see module docstring).

    Attributes:
        elev: elevation in degrees.
        azim: azimuth in degrees.
        radius: distance from the origin (normalised units).
        fov_deg: vertical field of view in degrees.
        res: image side in pixels.
    """

    elev: float
    azim: float
    radius: float = 2.2
    fov_deg: float = 60.0
    res: int = 224

    @property
    def eye(self) -> np.ndarray:
        e, a = math.radians(self.elev), math.radians(self.azim)
        r = self.radius
        return np.array([r * math.cos(e) * math.cos(a), r * math.sin(e), r * math.cos(e) * math.sin(a)])

    def cam_to_world(self) -> np.ndarray:
        """4x4 camera-to-world (OpenGL camera axes)."""
        return look_at_cam_to_world(self.eye)

    def world_to_cam(self) -> np.ndarray:
        """4x4 world-to-camera."""
        return np.linalg.inv(self.cam_to_world())

    @property
    def focal_px(self) -> float:
        """Focal length in pixels: ``(res / 2) / tan(fov / 2)``."""
        return 0.5 * self.res / math.tan(math.radians(self.fov_deg) / 2.0)

    def intrinsics(self) -> np.ndarray:
        """3x3 pinhole matrix K for pixel coordinates with y pointing down (OpenCV style)."""
        f, c = self.focal_px, self.res / 2.0
        return np.array([[f, 0.0, c], [0.0, f, c], [0.0, 0.0, 1.0]])

    def extrinsic_cv(self) -> np.ndarray:
        """4x4 world-to-camera in the OpenCV convention (x right, y down, z forward)."""
        flip = np.diag([1.0, -1.0, -1.0, 1.0])
        return flip @ self.world_to_cam()

    def with_res(self, res: int) -> "Camera":
        return Camera(self.elev, self.azim, self.radius, self.fov_deg, int(res))

    def to_dict(self) -> dict:
        return {"elev": self.elev, "azim": self.azim, "radius": self.radius, "fov_deg": self.fov_deg,
                "res": self.res, "eye": self.eye.tolist(), "cam_to_world": self.cam_to_world().tolist(),
                "intrinsics": self.intrinsics().tolist()}

    @staticmethod
    def from_dict(d: dict) -> "Camera":
        return Camera(float(d["elev"]), float(d["azim"]), float(d["radius"]), float(d["fov_deg"]), int(d["res"]))


def make_camera(elev: float, azim: float, radius: float = 2.2, fov_deg: float = 60.0, res: int = 224) -> Camera:
    """Build a :class:`Camera` after checking its parameters."""
    if not (radius > 1.0):
        raise ValueError(f"camera radius must be > 1 (the mesh fills the unit sphere), got {radius}")
    if not (0.0 < fov_deg < 180.0):
        raise ValueError(f"fov_deg must be in (0, 180), got {fov_deg}")
    if int(res) < 8:
        raise ValueError(f"res must be >= 8, got {res}")
    return Camera(float(elev), float(azim), float(radius), float(fov_deg), int(res))


def view_grid(n_elev: int = 3, n_azim: int = 50, elev_range: tuple[float, float] = (0.0, 30.0),
              radius: float = 2.2, fov_deg: float = 60.0, res: int = 224) -> list[Camera]:
    """The authors' training views, elevation-major: ``linspace(e0, e1, n_elev)`` x
    ``linspace(0, 360, n_azim + 1)[:-1]`` (3 x 50 = 150 views by default)."""
    elevs = np.linspace(elev_range[0], elev_range[1], n_elev) if n_elev > 1 else np.array([elev_range[0]])
    azims = np.linspace(0.0, 360.0, n_azim + 1)[:-1]
    return [make_camera(float(e), float(a), radius, fov_deg, res) for e in elevs for a in azims]


def novel_views(radius: float = 2.2, fov_deg: float = 60.0, res: int = 512) -> list[Camera]:
    """The 24 evaluation views of metrics.md: elevations {5, 20} x azimuths 15, 45, ..., 345."""
    return [make_camera(e, 15.0 + 30.0 * k, radius, fov_deg, res) for e in (5.0, 20.0) for k in range(12)]


@functools.lru_cache(maxsize=4096)
def _w2c_cached(cam: Camera) -> np.ndarray:
    return cam.world_to_cam()


def _w2c_tensor(cameras: Sequence[Camera], dtype: torch.dtype, device: torch.device | str) -> torch.Tensor:
    # Cameras are frozen (hashable): their matrices are computed once, not at every iteration.
    return torch.from_numpy(np.stack([_w2c_cached(c) for c in cameras])).to(dtype=dtype, device=device)


def project_points(points: torch.Tensor, w2c: torch.Tensor, focal: float, res: int | float
                   ) -> tuple[torch.Tensor, torch.Tensor]:
    """Differentiable perspective projection, functional core.

    Args:
        points: (V, ..., 3) world points, one batch per view.
        w2c: (V, 4, 4) world-to-camera matrices (OpenGL camera axes).
        focal: focal length in pixels.
        res: image side in pixels.

    Returns:
        ``(uv, depth)``: uv (V, ..., 2) pixel coordinates (u = column, v = row, see module doc) and
        depth (V, ...) planar depth (positive in front of the camera).
    """
    if w2c.ndim != 3 or w2c.shape[-2:] != (4, 4):
        raise ValueError(f"w2c must be (V, 4, 4), got {tuple(w2c.shape)}")
    if points.ndim < 2 or points.shape[-1] != 3 or points.shape[0] != w2c.shape[0]:
        raise ValueError(f"points must be (V, ..., 3) with V={w2c.shape[0]}, got {tuple(points.shape)}")
    V = w2c.shape[0]
    lead = [1] * (points.ndim - 2)
    R = w2c[:, :3, :3].reshape(V, *lead, 3, 3)
    t = w2c[:, :3, 3].reshape(V, *lead, 3)
    return _perspective((R @ points.unsqueeze(-1)).squeeze(-1) + t, focal, res)


def _perspective(pc: torch.Tensor, focal: float, res: int | float) -> tuple[torch.Tensor, torch.Tensor]:
    """(uv, depth) of camera-frame points ``pc`` (..., 3): :func:`project_points` after the rigid transform."""
    depth = -pc[..., 2]
    # Clamp keeps points at/behind the camera plane from producing inf/NaN gradients.
    z = depth.clamp_min(1e-6)
    c = 0.5 * float(res)
    u = c + focal * pc[..., 0] / z
    v = c - focal * pc[..., 1] / z
    return torch.stack([u, v], dim=-1), depth


def project(points: torch.Tensor, cameras: Sequence[Camera]) -> tuple[torch.Tensor, torch.Tensor]:
    """Project world points into each camera (all cameras share ``res`` and ``fov``).

    Args:
        points: (..., 3) world points (normalised frame); gradients flow to them.
        cameras: V cameras.

    Returns:
        uv (V, ..., 2) in pixels and depth (V, ...) planar depth.
    """
    if len(cameras) == 0:
        raise ValueError("need at least one camera")
    res = cameras[0].res
    if any(c.res != res or c.fov_deg != cameras[0].fov_deg for c in cameras):
        raise ValueError("all cameras of one call must share res and fov")
    w2c = _w2c_tensor(cameras, points.dtype, points.device)
    if points.ndim >= 2 and points.shape[-1] == 3 and not (torch.is_grad_enabled() and points.requires_grad):
        # Without gradients the points are multiplied by every view's rotation at once, (M, 3) @ (V, 3, 3)^T: the
        # numbers of project_points' per-point products of the points copied V times (bit for bit here), in a
        # third of the time over hundreds of views (FinalStrokes' loop views).
        V = len(cameras)
        pc = points.reshape(1, -1, 3) @ w2c[:, :3, :3].transpose(1, 2) + w2c[:, None, :3, 3]
        return _perspective(pc.reshape(V, *points.shape), cameras[0].focal_px, res)
    return project_points(points.unsqueeze(0).expand(len(cameras), *points.shape), w2c,
                          cameras[0].focal_px, res)
