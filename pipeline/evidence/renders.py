"""Read what the evidence stage needs from a render folder written by :func:`pipeline.render.render_views`.

Independent of :mod:`pipeline.render.targets` on purpose (that module loads the optimisation targets;
this one adds the ``freestyle_visible`` lines and returns plain numpy arrays):

* ``cameras.json``             -> list of :class:`~pipeline.geometry.cameras.Camera`;
* ``freestyle_visible/NNNN.png`` (or ``freestyle/``) -> ink (V, 1, R, R) float32, ``1 - gray / 255``;
* ``depth/NNNN.npy``           -> (V, R, R) float32 planar depth, ``inf`` = background;
* ``surface/NNNN.png``         -> (V, 3, R, R) float32 RGB in [0, 1].
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from pipeline.geometry.cameras import Camera

__all__ = ["load_cameras", "load_line_ink", "load_visible_ink", "load_depth", "load_surface",
           "visible_line_kind"]


def _meta(folder: Path) -> dict:
    p = folder / "cameras.json"
    if not p.is_file():
        raise FileNotFoundError(f"{p} not found (not a render folder?)")
    return json.loads(p.read_text())


def load_cameras(folder: str | Path) -> list[Camera]:
    """The cameras of a render folder, in view order."""
    return [Camera.from_dict(c) for c in _meta(Path(folder))["cameras"]]


def _names(folder: Path, sub: str, ext: str) -> list[Path]:
    n = len(_meta(folder)["cameras"])
    paths = [folder / sub / f"{i:04d}.{ext}" for i in range(n)]
    missing = [p.name for p in paths if not p.is_file()]
    if missing:
        raise FileNotFoundError(f"{folder / sub}: {len(missing)} of {n} views missing (first {missing[0]})")
    return paths


def load_line_ink(folder: str | Path, kind: str = "freestyle_visible") -> np.ndarray:
    """Line images of one kind (``freestyle_visible`` or ``freestyle``) as ink (V, 1, R, R) float32.

    ink = 1 - gray / 255 (1 = black line, 0 = white paper), the project's ink convention.
    """
    folder = Path(folder)
    gray = np.stack([np.asarray(Image.open(p).convert("L"), dtype=np.float32) for p in _names(folder, kind, "png")])
    return (1.0 - gray / 255.0)[:, None].astype(np.float32)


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
    meta = _meta(folder)
    kinds = meta.get("kinds", [])
    if "freestyle_visible" in kinds or (folder / "freestyle_visible").is_dir():
        return "freestyle_visible"
    if "freestyle" in kinds and not meta.get("settings", {}).get("hidden_lines", True):
        return "freestyle"
    raise ValueError(f"{folder} has no visible-only line renders: render the 'freestyle_visible' kind "
                     "(or 'freestyle' with hidden_lines = false)")


def load_depth(folder: str | Path) -> np.ndarray:
    """Depth maps (V, R, R) float32, planar depth along the view axis, ``inf`` = background."""
    folder = Path(folder)
    return np.stack([np.load(p) for p in _names(folder, "depth", "npy")]).astype(np.float32)


def load_surface(folder: str | Path) -> np.ndarray:
    """Surface renders (V, 3, R, R) float32 RGB in [0, 1]."""
    folder = Path(folder)
    paths = _names(folder, "surface", "png")
    rgb = np.stack([np.asarray(Image.open(p).convert("RGB"), dtype=np.float32) for p in paths])
    return (rgb / 255.0).transpose(0, 3, 1, 2).copy()
