"""Levelling a mesh on its ground: a scan's bench, a floor, a table top.

A photogrammetry scan comes in the axes of its reconstruction: with ``--up`` naming the nearest file axis, the
plane it stands on can still be tilted (foam_disc_scan: 24.6° at ``--up=-z``), and the training views, orbiting
the up axis at 0-30° of elevation, then see the bench edge-on on one side and from below on the other. Where the
largest plane of the surface (open3d RANSAC on area-uniform samples, refitted to its inliers) holds at least
``mesh.ground_share`` of the surface and is tilted by :data:`MIN_TILT` to :data:`MAX_TILT` degrees from the up axis,
the mesh is turned about the horizontal axis through both normals so that plane is level. A closed shape's largest
plane holds far less (every shared quality and held-out mesh: at most 0.26, and those stand within 0.1° of level
or at 90°: a seat, a wing, a face of fandisk).

The record also says where that plane lies (``height``, its y in the levelled frame) and how much of the surface
lies under it (``below``): a ground carries the shape, so nearly nothing lies under it (a seat has the legs). The
line drawings leave out the borders a scan's cut through its ground leaves (:mod:`pipeline.render.ground_lines`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["MIN_TILT", "MAX_TILT", "ground_rotation"]

#: a ground tilted less than this (degrees) is level already; one tilted more than :data:`MAX_TILT` is a wall
#: or a wrong ``--up`` rather than a tilted ground
MIN_TILT, MAX_TILT = 5.0, 45.0
#: surface samples the plane is fitted to; its points lie within this share of the bounding-box diagonal
SAMPLES, TOLERANCE = 20000, 0.005
#: a scan's ground is ragged: its own bumps and cut edge stay within this share of the bounding-box diagonal (ten
#: times the fit's tolerance); surface further under the plane lies below the ground
RAGGED = 0.05


def ground_rotation(V: np.ndarray, F: np.ndarray, share: float, seed: int = 0
                    ) -> tuple[np.ndarray | None, dict | None]:
    """The proper rotation (3, 3) that levels the ground of the y-up mesh ``V`` (n, 3), ``F`` (m, 3), or None.

    Returns:
        the rotation (None where the largest plane holds less than ``share`` of the area, stands within
        :data:`MIN_TILT` of level or beyond :data:`MAX_TILT`, or ``share`` is 0) and the record
        ``{"share", "tilt_deg", "levelled", "height", "below"}`` of that plane (None where ``share`` is 0 or there
        is no face): ``height`` its y after the rotation (input units), ``below`` the share of the surface samples
        more than :data:`RAGGED` under it.
    """
    if share <= 0 or len(F) == 0:
        return None, None
    import open3d as o3d
    import trimesh

    pts, _ = trimesh.sample.sample_surface(trimesh.Trimesh(V, F, process=False), SAMPLES, seed=seed)
    o3d.utility.random.seed(seed)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(pts, np.float64)))
    diag = float(np.linalg.norm(V.max(axis=0) - V.min(axis=0)))
    _, inliers = cloud.segment_plane(distance_threshold=TOLERANCE * diag, ransac_n=3, num_iterations=1000)
    on = np.asarray(pts, np.float64)[np.asarray(inliers)]
    n = np.linalg.svd(on - on.mean(axis=0), full_matrices=False)[2][2]  # the least-squares plane of the inliers
    n = n * (1.0 if n[1] >= 0 else -1.0)                               # the side the up axis points to
    tilt = float(np.degrees(np.arccos(np.clip(n[1], -1.0, 1.0))))
    side = (np.asarray(pts, np.float64) - on.mean(axis=0)) @ n    # signed heights above the plane
    record = {"share": round(len(inliers) / len(pts), 4), "tilt_deg": round(tilt, 2), "levelled": False,
              "height": float(on.mean(axis=0) @ n), "below": round(float((side < -RAGGED * diag).mean()), 4)}
    if record["share"] < share or not MIN_TILT <= tilt <= MAX_TILT:
        if tilt < MIN_TILT:
            record["height"] = float(on[:, 1].mean())
        return None, record
    axis = np.cross(n, [0.0, 1.0, 0.0])
    axis /= np.linalg.norm(axis)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    a = np.radians(tilt)                    # Rodrigues: n -> +y about n x y
    record["levelled"] = True
    return np.eye(3) + np.sin(a) * k + (1.0 - np.cos(a)) * (k @ k), record
