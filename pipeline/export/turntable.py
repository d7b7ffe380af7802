"""The turntable GIF: curve renders beside the surface renders, one frame per turntable view."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from ..io.atomic import atomic_write_bytes

__all__ = ["write_turntable_gif"]


def _label(img: Image.Image, text: str) -> Image.Image:
    from PIL import ImageDraw

    d = ImageDraw.Draw(img)
    d.text((4, 2), text, fill=(90, 90, 90))
    return img


def write_turntable_gif(path: str | Path, curve_ink: torch.Tensor, targets: torch.Tensor | None = None,
                        *, ms_per_frame: int = 80) -> None:
    """Turntable GIF: curve render (left) beside the target render (right).

    Args:
        curve_ink: (V, 1, R, R) ink of the curves.
        targets: (V, 3, R, R) RGB target renders in [0, 1] (optional).
    """
    frames = []
    for i in range(len(curve_ink)):
        left = ((1.0 - curve_ink[i, 0]).clamp(0, 1).numpy() * 255).astype(np.uint8)
        left = np.repeat(left[..., None], 3, axis=2)
        panels = [_label(Image.fromarray(left), "curves")]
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
