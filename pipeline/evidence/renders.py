"""What the evidence stage reads from a render folder: the loaders of :mod:`pipeline.render.targets` (re-exported
here) plus :func:`visible_line_kind`, which line folder can be lifted with a depth map:

* ``cameras.json``             -> list of :class:`~pipeline.geometry.cameras.Camera`;
* ``freestyle_visible/NNNN.png`` (or ``freestyle/``) -> ink (V, 1, R, R) float32, ``1 - gray / 255``;
* ``depth/NNNN.npy``           -> (V, R, R) float32 planar depth, ``inf`` = background;
* ``surface/NNNN.png``         -> (V, 3, R, R) float32 RGB in [0, 1].
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pipeline.render.targets import load_cameras, load_depth, load_line_ink, load_surface

__all__ = ["load_cameras", "load_line_ink", "load_visible_ink", "load_depth", "load_surface",
           "visible_line_kind"]


def load_visible_ink(folder: str | Path) -> np.ndarray:
    """The visible-only Freestyle lines (``freestyle_visible/``) as ink (V, 1, R, R) float32."""
    return load_line_ink(folder, "freestyle_visible")


def visible_line_kind(folder: str | Path) -> str:
    """Which line folder of a render holds visible-only lines.

    ``freestyle_visible`` when it was rendered, else ``freestyle`` when that job had
    ``hidden_lines = false``. Hidden-line drawings cannot be lifted with a depth map (a hidden line
    has no depth in it), so a folder with only hidden-line Freestyle images raises ``ValueError``.
    """
    folder = Path(folder)
    meta = json.loads((folder / "cameras.json").read_text())
    kinds = meta.get("kinds", [])
    if "freestyle_visible" in kinds or (folder / "freestyle_visible").is_dir():
        return "freestyle_visible"
    if "freestyle" in kinds and not meta.get("settings", {}).get("hidden_lines", True):
        return "freestyle"
    raise ValueError(f"{folder} has no visible-only line renders: render the 'freestyle_visible' kind "
                     "(or 'freestyle' with hidden_lines = false)")
