"""How cluttered a mesh's hidden-line drawings are: whether stage I's targets carry the hidden lines.

The paper draws its targets "without accounting for occlusions": the hidden lines say where a stroke on the far side
of a shape shows through (no Janus strokes on the wrong side). On one solid that is its far side: a ray through a
pixel the shape covers meets its surface twice, four times where a leg passes behind the body. An assembly of parts
inside a shell draws every inner part through the walls, a black tangle in which any stroke inside the outline lies
near some line, and the optimisation pulls strokes through the space between the parts.

:func:`depth_complexity` counts the layers: per training view, the mean number of times the rays through the pixels
the shape covers meet the surface (open3d ray casts of the render copy). Measured on the 48 training views of the
``cpu`` preset: 2.05-2.41 on every quality and held-out mesh (nefertiti 2.05, spot 2.15, cow 2.23, camel 2.33,
suzanne 2.41), the 13-part milk truck 2.62, the ShapeNet car 3.93 and the CAD engine 6.26 (their inner parts, which
the interior removal keeps because some gap shows them). Where the mean over the views is above
``render.hidden_layers_max`` (3) every training view's target is its visible-line drawing, and the hidden-line pass is
not rendered; at or below it the targets are the hidden-line drawings as ever.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

__all__ = ["depth_complexity", "LAYER_RES"]

#: the rays are cast at this resolution (a mean over pixels: the training resolution would give the same)
LAYER_RES = 128


def depth_complexity(vertices: np.ndarray, faces: np.ndarray, cameras: Sequence, res: int = LAYER_RES) -> np.ndarray:
    """(V,) per camera the mean number of surface crossings of the rays through the pixels the mesh covers (0 for a
    view that sees nothing): the layers a hidden-line drawing of that view draws through."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(vertices, dtype=np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(faces, dtype=np.uint32)))
    flip = np.diag([1.0, -1.0, -1.0, 1.0])       # OpenGL camera axes (pipeline.geometry.cameras) -> open3d's
    out = []
    for cam in cameras:
        c = cam.with_res(res)
        K = np.array([[c.focal_px, 0.0, 0.5 * res], [0.0, c.focal_px, 0.5 * res], [0.0, 0.0, 1.0]])
        ext = flip @ np.linalg.inv(np.asarray(c.cam_to_world(), dtype=np.float64))
        rays = o3d.t.geometry.RaycastingScene.create_rays_pinhole(o3d.core.Tensor(K), o3d.core.Tensor(ext), res, res)
        n = scene.count_intersections(rays).numpy()
        out.append(float(n[n > 0].mean()) if (n > 0).any() else 0.0)
    return np.asarray(out)
