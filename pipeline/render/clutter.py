"""How cluttered a mesh's hidden-line drawings are: whether stage I's targets carry the hidden lines.

The paper draws its targets "without accounting for occlusions": the hidden lines say where a stroke on the far side
of a shape shows through (no Janus strokes on the wrong side). On one solid they are a few contours: spot's hidden
lines (those of the hidden-line drawing that its visible-line drawing does not hold) cover 2 % of the pixels its
surface covers in a training view, bunny's, nefertiti's and fandisk's about 5 %, the low-poly cow's 9 %. An assembly
of parts inside a shell draws every inner panel through the walls: the CAD engine's hidden lines cover 38 % of its
surface pixels, a black tangle in which any stroke inside the outline lies near some line, so the optimisation pulls
strokes through the space between the parts.

:func:`hidden_clutter` is that share, ``|hidden line pixels not on a visible line| / |surface pixels|`` per view.
The training render stage measures it on :func:`probe_views` (four views, one from each side) first; where their
mean is above ``render.hidden_clutter_max`` every training view's target is its visible-line drawing (and the
hidden-line pass is not rendered); at or below it the targets are the hidden-line drawings as ever.
"""

from __future__ import annotations

import numpy as np

__all__ = ["hidden_clutter", "probe_views", "N_PROBES"]

#: training views the clutter is measured on
N_PROBES = 4


def hidden_clutter(hidden_ink: np.ndarray, visible_ink: np.ndarray, depth: np.ndarray,
                   threshold: float = 0.5) -> np.ndarray:
    """(V,) share of each view's surface pixels (finite depth) that a hidden line covers and no visible line does.

    Args:
        hidden_ink, visible_ink: (V, R, R) or (V, 1, R, R) ink in [0, 1] of the hidden-line and the visible-line
            drawings of the same views; a line pixel has ink above ``threshold``.
        depth: (V, R, R) depth maps (inf = no surface).
    """
    h = np.asarray(hidden_ink).reshape(np.asarray(depth).shape) > threshold
    v = np.asarray(visible_ink).reshape(h.shape) > threshold
    surface = np.isfinite(np.asarray(depth)).sum(axis=(1, 2))
    return (h & ~v).sum(axis=(1, 2)) / np.maximum(surface, 1)


def probe_views(n_elev: int, n_azim: int, n: int = N_PROBES) -> list[int]:
    """Indices into the elevation-major training grid (:func:`pipeline.geometry.cameras.view_grid`) of ``n`` views
    spread over the azimuths, the elevations taken in turn: four views, one from each side."""
    out = []
    for j in range(n):
        e = j % n_elev
        a = int(round(j * n_azim / n)) % n_azim
        out.append(e * n_azim + a)
    return sorted(set(out))
