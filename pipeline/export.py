"""Result files: ``curves.json`` (the interchange format other tools read) and the turntable GIF."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from PIL import Image

from . import curves as C
from .cache import atomic_write_bytes, atomic_write_json
from .cameras import Camera, project
from .errors import UserError
from .raster import rasterize_polylines, recommended_samples, stroke_width_px

__all__ = ["curves_document", "write_curves_json", "read_curves_json", "render_curves", "write_turntable_gif"]

FORMAT = "wir3d-curves"
VERSION = 1


def curves_document(stage_curves: Sequence[tuple[int, torch.Tensor]], center: Sequence[float], scale: float) -> dict:
    """The ``curves.json`` document.

    Args:
        stage_curves: pairs (stage number, (N, 4, 3) curves in the normalised frame).
        center, scale: the normalisation (original = points * scale + center).
    """
    items = []
    for stage, cv in stage_curves:
        for c in cv.detach().cpu().double().numpy():
            items.append({"points": [[float(x) for x in p] for p in c], "stage": int(stage)})
    return {"format": FORMAT, "version": VERSION, "frame": "normalized",
            "normalization": {"center": [float(x) for x in center], "scale": float(scale)}, "curves": items}


def write_curves_json(path: str | Path, doc: dict) -> None:
    atomic_write_json(path, doc)


def read_curves_json(path: str | Path) -> tuple[torch.Tensor, np.ndarray, dict]:
    """Read ``curves.json`` -> ((N, 4, 3) curves in the normalised frame, (N,) stage numbers, document)."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except FileNotFoundError:
        raise UserError(f"curves file not found: {p}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UserError(f"curves file {p} is not valid JSON: {e}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise UserError(f"{p} is not a {FORMAT} file")
    pts = np.asarray([c["points"] for c in doc["curves"]], dtype=np.float64).reshape(-1, 4, 3)
    stages = np.asarray([int(c.get("stage", 1)) for c in doc["curves"]], dtype=np.int64)
    return torch.from_numpy(pts).float(), stages, doc


def render_curves(curves: torch.Tensor, cameras: list[Camera], *, width_at_512: float = 3.0,
                  samples: int | None = None, chunk: int = 8) -> torch.Tensor:
    """Ink renders of ``curves`` (N, 4, 3) in each camera: (V, 1, R, R), no gradient."""
    res = cameras[0].res
    S = samples or recommended_samples(res)
    out = []
    with torch.no_grad():
        pts = C.evaluate(curves.float(), S)
        for i in range(0, len(cameras), chunk):
            uv, _ = project(pts, cameras[i : i + chunk])
            out.append(rasterize_polylines(uv, res, stroke_width_px(res, width_at_512)))
    if not out:
        return torch.zeros(0, 1, res, res)
    return torch.cat(out)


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
