"""The SVG path data of a 3D cubic Bézier seen by one camera: its visible and hidden runs, each as cubic
segments where the projection allows.

* :func:`visibility_runs` splits each curve into maximal runs of parameter ``[a, b]`` that the mesh hides or
  does not hide. A sample is hidden when the ray from the camera centre hits the mesh more than ``margin``
  before it (:func:`pipeline.evaluate.lines.hidden_samples`, the visible-line metrics' test); the curve is
  sampled at ``samples`` parameters and every change of state is located by bisection on the parameter
  (:data:`BISECT_STEPS` halvings: 1/256 of a sample spacing).
* :func:`fit_segments` draws one run. A perspective projection of a cubic Bézier is a *rational* cubic, not a
  cubic, but the cubic whose control points are the projected control points of the run's sub-curve (de
  Casteljau splitting, :func:`pipeline.geometry.curves.sub_curves`) has the same ends and end tangents and is close when the run is
  short or shallow in depth. It is kept when it lies within :data:`FIT_TOL_PX` (0.25 px) of the projected
  curve: the symmetric Hausdorff distance between the two, each sampled at :data:`CHECK_SAMPLES` parameters
  and read as a polyline. Otherwise the run is halved and each half fitted again, down to
  :data:`MAX_DEPTH` halvings; a piece that still fails (or has a control point behind the camera) is drawn as
  the polyline of its projected samples.

Coordinates are image pixels of :mod:`pipeline.geometry.cameras` (u = column, v = row, row 0 at the top).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from ..geometry.cameras import Camera, project
from ..geometry.curves import sub_curves

__all__ = ["FIT_TOL_PX", "MAX_DEPTH", "CHECK_SAMPLES", "BISECT_STEPS", "bezier_points",
           "visibility_runs", "hausdorff_px", "fit_segments", "start_point", "path_data"]

#: largest distance (pixels) between a run's projection and the cubic segments drawn for it
FIT_TOL_PX = 0.25
#: most halvings of a run before a piece is drawn as a polyline (2^6 = 64 pieces)
MAX_DEPTH = 6
#: samples per piece of both the projected curve and its cubic when they are compared
CHECK_SAMPLES = 64
#: halvings of the parameter interval that locate a change between visible and hidden
BISECT_STEPS = 8
_IN_FRONT = 1e-6


def bezier_points(P: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Points of the cubic(s) ``P`` ((4, D) or (K, 4, D)) at ``t`` ((S,) or, batched, (K,)):
    (S, D), or (K, D) for the batched form (one parameter per curve)."""
    t = np.asarray(t, dtype=np.float64)
    s = 1.0 - t
    b = np.stack([s ** 3, 3 * t * s ** 2, 3 * t ** 2 * s, t ** 3], axis=-1)  # (S, 4) / (K, 4)
    if P.ndim == 2:
        return b @ P
    return np.einsum("kj,kjd->kd", b, P)


def _hidden(points: np.ndarray, eye: np.ndarray, scene: Any, margin: float) -> np.ndarray:
    from ..evaluate.lines import hidden_samples

    return hidden_samples(points, eye, scene, margin)


def visibility_runs(curves: np.ndarray, cam: Camera, scene: Any, margin: float, samples: int
                    ) -> list[list[tuple[float, float, bool]]]:
    """Per curve of ``curves`` (N, 4, 3) (normalised frame), its runs ``(a, b, hidden)`` in parameter order,
    covering ``[0, 1]`` (consecutive runs share their end and alternate ``hidden``).

    Args:
        scene: ``open3d.t.geometry.RaycastingScene`` of the mesh, or None (everything visible).
        margin: world units; see :func:`pipeline.evaluate.lines.hidden_samples`.
        samples: parameters ``linspace(0, 1, samples)`` tested before the changes are bisected.
    """
    P = np.asarray(curves, dtype=np.float64)
    N = len(P)
    if scene is None or N == 0:
        return [[(0.0, 1.0, False)] for _ in range(N)]
    eye = np.asarray(cam.eye, dtype=np.float64)
    t = np.linspace(0.0, 1.0, int(samples))
    pts = np.einsum("sj,njd->nsd", np.stack([(1 - t) ** 3, 3 * t * (1 - t) ** 2, 3 * t ** 2 * (1 - t), t ** 3], 1), P)
    hid = _hidden(pts.reshape(-1, 3), eye, scene, margin).reshape(N, len(t))
    n_idx, k_idx = np.nonzero(hid[:, 1:] != hid[:, :-1])
    lo, hi = t[k_idx].copy(), t[k_idx + 1].copy()
    state_lo = hid[n_idx, k_idx]
    for _ in range(BISECT_STEPS if len(n_idx) else 0):
        mid = 0.5 * (lo + hi)
        h = _hidden(bezier_points(P[n_idx], mid), eye, scene, margin)
        same = h == state_lo
        lo, hi = np.where(same, mid, lo), np.where(same, hi, mid)
    cut = 0.5 * (lo + hi)
    runs: list[list[tuple[float, float, bool]]] = []
    for n in range(N):
        cuts = cut[n_idx == n]
        ends = [0.0, *cuts.tolist(), 1.0]
        first = bool(hid[n, 0])
        runs.append([(ends[j], ends[j + 1], first ^ bool(j % 2)) for j in range(len(ends) - 1)])
    return runs


def _project(cam: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    uv, depth = project(torch.from_numpy(np.ascontiguousarray(points, dtype=np.float64)), [cam])
    return uv[0].numpy(), depth[0].numpy()


def _point_polyline_distance(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """(M,) distance of each of ``points`` (M, 2) to the polyline ``line`` (K, 2)."""
    a, d = line[:-1], line[1:] - line[:-1]                      # (K-1, 2)
    w = points[:, None, :] - a[None]                             # (M, K-1, 2)
    dd = np.maximum((d * d).sum(-1), 1e-18)
    s = np.clip((w * d[None]).sum(-1) / dd[None], 0.0, 1.0)
    return np.sqrt(((w - s[..., None] * d[None]) ** 2).sum(-1)).min(axis=1)


def hausdorff_px(a: np.ndarray, b: np.ndarray) -> float:
    """Symmetric Hausdorff distance between two polylines (M, 2) and (K, 2)."""
    return float(max(_point_polyline_distance(a, b).max(), _point_polyline_distance(b, a).max()))


def fit_segments(P: np.ndarray, a: float, b: float, cam: Camera, tol: float = FIT_TOL_PX,
                 depth: int = MAX_DEPTH) -> list[tuple[str, np.ndarray]]:
    """The part ``[a, b]`` of the cubic ``P`` (4, 3) in ``cam`` as SVG segments after its start point:
    ``("C", (3, 2) control points 1..3)`` or ``("L", (K, 2) points)``; the first segment starts at the
    projection of ``P(a)``, each next one where the previous ends."""
    ts = np.linspace(a, b, CHECK_SAMPLES)
    uvt, dt = _project(cam, bezier_points(P, ts))
    uvq, dq = _project(cam, sub_curves(torch.from_numpy(np.asarray(P, np.float64))[None], a, b)[0].numpy())
    if (dq > _IN_FRONT).all() and (dt > _IN_FRONT).all():
        cubic = bezier_points(uvq, np.linspace(0.0, 1.0, CHECK_SAMPLES))
        if hausdorff_px(cubic, uvt) <= tol:
            return [("C", uvq[1:])]
    if depth <= 0:
        return [("L", uvt[1:])]
    m = 0.5 * (a + b)
    return fit_segments(P, a, m, cam, tol, depth - 1) + fit_segments(P, m, b, cam, tol, depth - 1)


def path_data(start: np.ndarray, segments: list[tuple[str, np.ndarray]]) -> str:
    """The ``d`` attribute: ``M`` at ``start`` (2,), then the segments of :func:`fit_segments` (0.01 px)."""
    def xy(p: np.ndarray) -> str:
        return f"{p[0]:.2f},{p[1]:.2f}"

    out = [f"M {xy(start)}"]
    for kind, pts in segments:
        out.append(f"{kind} " + " ".join(xy(p) for p in pts))
    return " ".join(out)


def start_point(P: np.ndarray, a: float, cam: Camera) -> np.ndarray:
    """(2,) projection of the point of ``P`` (4, 3) at parameter ``a``."""
    return _project(cam, bezier_points(P, np.asarray([a]))[0:1])[0][0]
