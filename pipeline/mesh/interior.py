"""Hidden interiors: the faces that no viewpoint outside the mesh can see (open3d ray casts).

A face is *visible* when some ray from one of its sample points escapes to infinity without meeting another
surface; a viewpoint outside the convex hull that sees the point lies on such a ray, so "no escaping ray"
means "never seen from outside". Rays ignore normals, so either side of a face counts (double-sided CAD
parts, single-sided sheets, the inside of an open cup or vase).

The test runs in levels of growing cost, each on the faces no earlier level found visible: the centroid
along 64 directions, then 7 points per face (centroid, near each corner, near each edge's midpoint, all
inset) along 512 directions, then 45 points (a barycentric lattice reaching into the corners and along the
edges) along 512 directions. The last level runs only on hidden faces that share a vertex with a visible one
(a face seen only near an edge or a corner touches a face seen there), flooding on from each face it finds
visible. Directions are Fibonacci-sphere points in bit-reversed order (every prefix is spread over the
sphere), cast in chunks, so a face leaves the test at the first ray that escapes: ordinary faces cost a few
rays, only hidden faces (and narrow crevices) pay for the dense levels. A ray budget bounds the work on huge
meshes with large interiors: the later levels then use fewer directions or are skipped. Deterministic: no random numbers.

:data:`MIN_AREA_FRACTION`: a mesh whose hidden faces are less than 0.2 % of its area keeps them all. Closed
ordinary meshes hold a few such faces where the surface folds through itself (cow 0.03 %, camel 0.01 %,
horse 0.001 % of the area); removing them would punch holes into a closed surface (its distance field turns
from signed to unsigned) for nothing a render could show.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..checks import check_shape

__all__ = ["InteriorResult", "find_hidden_faces", "fibonacci_directions", "MIN_AREA_FRACTION", "RAY_BUDGET"]

#: (sample set, number of directions) per level; see the module docstring
_LEVELS = (("centroid", 64), ("seven", 512), ("lattice", 512))
#: rays one ``test_occlusions`` call casts at most (96 MB of float32 rays)
_CHUNK_RAYS = 4_000_000
#: rays the whole test casts at most (about 30 s on two cores): later levels get a prefix of their directions
RAY_BUDGET = 100_000_000
#: a later level that the budget would leave fewer directions than this is skipped
_MIN_DIRECTIONS = 64
#: hidden faces below this share of the surface area are kept (see the module docstring)
MIN_AREA_FRACTION = 0.002
#: a ray starts this far from its sample (x bounding-box diagonal) so it does not meet its own face
_TNEAR = 1e-5


@dataclass
class InteriorResult:
    """Output of :func:`find_hidden_faces`."""

    hidden: np.ndarray        # (F,) bool: True = no outside viewpoint sees the face
    area_fraction: float      # share of the surface area that is hidden, in [0, 1]
    rays: int                 # rays cast
    levels: list              # [sample set, directions, faces tried] of each level (round) run
    seconds: float


def fibonacci_directions(n: int) -> np.ndarray:
    """(n, 3) float64 unit vectors on the Fibonacci sphere, reordered so every prefix is spread out.

    The order is the bit reversal of the index (van der Corput in z) for ``n`` a power of two.
    """
    i = np.arange(n, dtype=np.float64)
    z = 1.0 - (2.0 * i + 1.0) / n
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    d = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    bits = max(1, int(np.ceil(np.log2(n))))
    rev = np.array([int(format(k, f"0{bits}b")[::-1], 2) for k in range(1 << bits)])
    return d[rev[rev < n]]


def _barycentric(kind: str) -> np.ndarray:
    """(S, 3) barycentric weights of the sample points of one level (all strictly inside the triangle)."""
    if kind == "centroid":
        return np.full((1, 3), 1.0 / 3.0)
    if kind == "seven":
        near_corner = np.full((3, 3), 0.1) + np.eye(3) * 0.7      # (0.8, 0.1, 0.1) and rotations
        near_edge = np.full((3, 3), 0.45) - np.eye(3) * 0.35      # (0.1, 0.45, 0.45) and rotations
        return np.concatenate([np.full((1, 3), 1.0 / 3.0), near_corner, near_edge])
    m = 8  # lattice i + j + k = m with its corners and edges (45 points), inset 2 % toward the centroid
    w = np.asarray([(i, j, m - i - j) for i in range(m + 1) for j in range(m + 1 - i)], dtype=np.float64) / m
    return 0.98 * w + 0.02 / 3.0


def _incidence(v: np.ndarray, f: np.ndarray):
    """(F, W) sparse face-vertex incidence, vertices welded by position (seams and split parts touch)."""
    from scipy.sparse import csr_matrix

    _, weld = np.unique(v, axis=0, return_inverse=True)
    cols = weld.reshape(-1)[f].reshape(-1)
    rows = np.repeat(np.arange(len(f)), 3)
    return csr_matrix((np.ones(len(rows), dtype=np.float32), (rows, cols)), shape=(len(f), int(cols.max()) + 1))


def _touching(incidence, mask: np.ndarray) -> np.ndarray:
    """(F,) bool: faces sharing a vertex with a face of ``mask``."""
    at_vertex = incidence.T @ mask.astype(np.float32)
    return (incidence @ at_vertex) > 0


def find_hidden_faces(vertices: np.ndarray, faces: np.ndarray, *, ray_budget: int = RAY_BUDGET,
                      threads: int = 0) -> InteriorResult:
    """Which faces no viewpoint outside the mesh sees (the hidden interior).

    Args:
        vertices: (V, 3) float positions, any frame and unit (the ray offset is relative to the bbox diagonal).
        faces: (F, 3) int triangle indices into ``vertices``.
        ray_budget: rays cast at most (roughly: the first level always runs). A later level gets the prefix of
            its directions the budget affords, and is skipped below 64: the faces no level run so far saw are
            then hidden (only huge meshes with large interiors get there).
        threads: open3d threads (0 = all cores).

    Returns:
        :class:`InteriorResult` with ``hidden`` (F,) bool and the hidden share of the area (unitless).
    """
    import open3d as o3d

    t0 = time.perf_counter()
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    check_shape(v, ["V", "3"], "vertices", min_len=1)
    check_shape(f, ["F", "3"], "faces", min_len=1)
    tri = v[f]                                              # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    diag = float(np.linalg.norm(v.max(0) - v.min(0))) or 1.0
    origin = v.min(0)  # rays in float32 relative to the bbox corner: precision does not depend on the frame

    scene = o3d.t.geometry.RaycastingScene(nthreads=threads)
    scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray((v - origin) / diag, dtype=np.float32)),
                        o3d.core.Tensor(np.ascontiguousarray(f, dtype=np.uint32)))

    visible = np.zeros(len(f), dtype=bool)
    rays, levels = 0, []

    def cast(todo: np.ndarray, kind: str, n_dirs: int) -> np.ndarray:
        """The faces of ``todo`` that some ray of this level leaves from (chunks of 4, 8, 16, ... directions:
        most faces leave after the first ones)."""
        nonlocal rays
        w = _barycentric(kind)                                                   # (S, 3)
        pts = np.einsum("sk,fkd->fsd", w, (tri[todo] - origin) / diag).astype(np.float32)  # (T, S, 3)
        dirs = fibonacci_directions(n_dirs).astype(np.float32)
        seen_all = np.zeros(len(todo), dtype=bool)
        left = np.arange(len(todo))
        start, step = 0, 4
        while start < len(dirs) and len(left):
            k = int(max(1, min(step, len(dirs) - start, _CHUNK_RAYS // (len(left) * len(w)))))
            o = np.broadcast_to(pts[left][:, :, None, :], (len(left), len(w), k, 3))
            r = np.concatenate([o, np.broadcast_to(dirs[start:start + k], o.shape)], axis=-1)
            occluded = scene.test_occlusions(o3d.core.Tensor(np.ascontiguousarray(r.reshape(-1, 6))),
                                             tnear=_TNEAR, nthreads=threads).numpy()
            rays += occluded.size
            seen = ~occluded.reshape(len(left), -1).all(axis=1)
            seen_all[left[seen]] = True
            left = left[~seen]
            start, step = start + k, 2 * step
        return seen_all

    def affordable(n_faces: int, kind: str, n_dirs: int) -> int:
        d = min(n_dirs, (ray_budget - rays) // max(1, n_faces * len(_barycentric(kind))))
        return int(d) if d >= _MIN_DIRECTIONS else 0

    (k1, d1), (k2, d2), (k3, d3) = _LEVELS
    todo = np.arange(len(f))
    visible[todo[cast(todo, k1, d1)]] = True
    levels.append([k1, d1, len(todo)])
    todo = np.flatnonzero(~visible)
    if len(todo) and (d := affordable(len(todo), k2, d2)):
        visible[todo[cast(todo, k2, d)]] = True
        levels.append([k2, d, len(todo)])
        # the dense level floods from the visible faces: a face seen only near its edges or corners touches a
        # face seen there too, so only hidden faces sharing a vertex (by position) with a visible one are tried
        incidence = _incidence(v, f)
        tried = np.zeros(len(f), dtype=bool)
        newly = visible.copy()
        while True:
            front = np.flatnonzero(~visible & ~tried & _touching(incidence, newly))
            if len(front) == 0 or not (d := affordable(len(front), k3, d3)):
                break
            tried[front] = True
            newly = np.zeros(len(f), dtype=bool)
            newly[front[cast(front, k3, d)]] = True
            visible |= newly
            levels.append([k3, d, len(front)])
    hidden = ~visible
    total = float(area.sum())
    frac = float(area[hidden].sum() / total) if total > 0 else 0.0
    return InteriorResult(hidden=hidden, area_fraction=frac, rays=int(rays), levels=levels,
                          seconds=time.perf_counter() - t0)

