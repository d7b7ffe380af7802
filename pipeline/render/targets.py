"""Target images of the optimisation, read from a render folder (see ``pipeline.render``).

A render folder holds ``cameras.json``, ``freestyle/NNNN.png`` (black lines on white), ``surface/NNNN.png``
(RGB, white background) and ``depth/NNNN.npy`` (planar depth, inf = background).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from ..geometry.cameras import Camera

__all__ = ["RenderSet", "load_render_set", "canny_ink", "stage2_line_targets"]


@dataclass
class RenderSet:
    """Everything rendered for one list of views.

    Attributes:
        cameras: V cameras (all at the same resolution R).
        freestyle: (V, 1, R, R) ink in [0, 1] (1 = line) or None.
        freestyle_visible: (V, 1, R, R) ink of the visible lines only (hidden lines off) or None.
        surface: (V, 3, R, R) RGB in [0, 1] or None.
        depth: (V, R, R) planar depth (inf = background) or None.
    """

    cameras: list[Camera]
    freestyle: torch.Tensor | None
    surface: torch.Tensor | None
    depth: torch.Tensor | None
    freestyle_visible: torch.Tensor | None = None

    @property
    def res(self) -> int:
        return self.cameras[0].res


def _stack_png(paths: list[Path], mode: str) -> np.ndarray:
    return np.stack([np.asarray(Image.open(p).convert(mode), dtype=np.float32) / 255.0 for p in paths])


def load_render_set(folder: str | Path) -> RenderSet:
    """Load a render folder written by :func:`pipeline.render.render_views`."""
    folder = Path(folder)
    meta = json.loads((folder / "cameras.json").read_text())
    cams = [Camera.from_dict(c) for c in meta["cameras"]]
    n = len(cams)
    names = [f"{i:04d}" for i in range(n)]
    fs = sf = dp = fv = None
    if (folder / "freestyle").is_dir():
        gray = _stack_png([folder / "freestyle" / f"{s}.png" for s in names], "L")
        fs = torch.from_numpy(1.0 - gray)[:, None]
    if (folder / "freestyle_visible").is_dir():
        gray = _stack_png([folder / "freestyle_visible" / f"{s}.png" for s in names], "L")
        fv = torch.from_numpy(1.0 - gray)[:, None]
    if (folder / "surface").is_dir():
        rgb = _stack_png([folder / "surface" / f"{s}.png" for s in names], "RGB")
        sf = torch.from_numpy(rgb).permute(0, 3, 1, 2).contiguous()
    if (folder / "depth").is_dir():
        dp = torch.from_numpy(np.stack([np.load(folder / "depth" / f"{s}.npy") for s in names]).astype(np.float32))
    return RenderSet(cams, fs, sf, dp, fv)


def canny_ink(rgb: torch.Tensor, *, sigma: float = 1.5, low: float = 0.05, high: float = 0.15) -> torch.Tensor:
    """Canny edges of surface renders as ink maps.

    Args:
        rgb: (V, 3, H, W) in [0, 1].
        sigma: Gaussian sigma of the Canny detector (pixels).
        low, high: hysteresis thresholds on the gradient magnitude of the [0, 1] grey image.

    Returns:
        (V, 1, H, W) float32, 1 on edge pixels.
    """
    from skimage.feature import canny

    grey = (0.299 * rgb[:, 0] + 0.587 * rgb[:, 1] + 0.114 * rgb[:, 2]).numpy()
    edges = [canny(g, sigma=sigma, low_threshold=low, high_threshold=high) for g in grey]
    return torch.from_numpy(np.stack(edges).astype(np.float32))[:, None]


def stage2_line_targets(renders: RenderSet, *, sigma: float = 1.5, low: float = 0.05,
                        high: float = 0.15) -> torch.Tensor:
    """Stage-II line targets for the weight-free loss: Freestyle lines united with Canny edges of the
    surface render, so texture features (spots, seams, eyes) become targets. (V, 1, R, R)."""
    if renders.surface is None:
        raise ValueError("stage-II line targets need surface renders")
    edges = canny_ink(renders.surface, sigma=sigma, low=low, high=high)
    if renders.freestyle is None:
        return edges
    return torch.maximum(renders.freestyle, edges)
