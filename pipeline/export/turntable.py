"""The turntable GIF: curve renders (parts behind the surface grey) beside the surface renders, one frame per
turntable view."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from PIL import Image

from ..io.atomic import atomic_write_bytes

__all__ = ["turntable_ink", "write_turntable", "write_turntable_gif", "TURNTABLE_MARGIN"]


#: for the picture, a curve sample counts as hidden only when the surface is this far (normalised units)
#: in front of it: strokes on a silhouette graze the surface, and the metric's 0.01 dashes them
TURNTABLE_MARGIN = 0.04


def turntable_ink(curves: torch.Tensor, cameras: Sequence, scene, width_at_512: float, hidden: float
                  ) -> torch.Tensor:
    """(V, 1, R, R) ink of ``curves`` (N, 4, 3) in ``cameras``, the parts the mesh in ``scene`` (a
    :func:`pipeline.geometry.distance.raycasting_scene`) hides (:data:`TURNTABLE_MARGIN`) at ``hidden`` times
    their ink (a depth cue: visible strokes black, hidden ones grey; 1 = all alike)."""
    from ..evaluate.lines import render_visible_curves
    from ..geometry.curves import evaluate
    from ..raster import recommended_samples
    from ..render.curves import render_curves

    ink = render_curves(curves, cameras, width_at_512=width_at_512)
    if hidden >= 1 or not len(curves):
        return ink
    pts = evaluate(curves.float(), recommended_samples(cameras[0].res))
    seen = render_visible_curves(pts, cameras, scene, width_at_512, margin=TURNTABLE_MARGIN)
    return torch.maximum(seen.to(ink.dtype), float(hidden) * ink)


def write_turntable(path: str | Path, curves: torch.Tensor, renders, scene, *, width_at_512: float,
                    hidden: float) -> None:
    """``turntable.gif`` of ``curves`` (N, 4, 3) (:func:`turntable_ink`) beside the surface renders of
    ``renders`` (the ``render_turntable`` set: its cameras and surface images)."""
    ink = turntable_ink(curves, renders.cameras, scene, width_at_512, hidden)
    write_turntable_gif(path, ink, renders.surface, label="curves" if hidden >= 1 else "curves (grey = hidden)")


def _label(img: Image.Image, text: str) -> Image.Image:
    from PIL import ImageDraw

    d = ImageDraw.Draw(img)
    d.text((4, 2), text, fill=(90, 90, 90))
    return img


def write_turntable_gif(path: str | Path, curve_ink: torch.Tensor, targets: torch.Tensor | None = None,
                        *, ms_per_frame: int = 80, label: str = "curves") -> None:
    """Turntable GIF: curve render (left, captioned ``label``) beside the target render (right).

    Args:
        curve_ink: (V, 1, R, R) ink of the curves.
        targets: (V, 3, R, R) RGB target renders in [0, 1] (optional).
    """
    frames = []
    for i in range(len(curve_ink)):
        left = ((1.0 - curve_ink[i, 0]).clamp(0, 1).numpy() * 255).astype(np.uint8)
        left = np.repeat(left[..., None], 3, axis=2)
        panels = [_label(Image.fromarray(left), label)]
        if targets is not None:
            right = (targets[i].permute(1, 2, 0).clamp(0, 1).numpy() * 255).astype(np.uint8)
            panels.append(_label(Image.fromarray(right), "target"))
        w = sum(p.width for p in panels)
        frame = Image.new("RGB", (w, panels[0].height), (255, 255, 255))
        x = 0
        for p in panels:
            frame.paste(p, (x, 0))
            x += p.width
        frames.append(frame.convert("P", palette=Image.ADAPTIVE, colors=128))
    if not frames:
        raise ValueError("no frames for the turntable")
    buf = io.BytesIO()
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], duration=ms_per_frame, loop=0)
    atomic_write_bytes(path, buf.getvalue())
