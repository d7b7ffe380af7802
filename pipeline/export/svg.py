"""``svg/<view>.svg``: the curves seen from each novel view (the 24 evaluation views of metrics.md).

One ``<path>`` per curve: the curve sampled exactly as the renders sample it
(:func:`pipeline.raster.recommended_samples`), projected with the view's camera, drawn black with the
rendered stroke width (:func:`pipeline.raster.stroke_width_px`) on a white ``res`` x ``res`` page; row 0
is the top, as in the images. Each path carries its curve index and stage (``data-curve``,
``data-stage``, class ``stage-1`` / ``stage-2`` / ``stage-refine``) so it can be restyled.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence
from xml.sax.saxutils import quoteattr

import torch

from ..geometry.cameras import Camera, novel_views, project
from ..geometry.curves import evaluate
from ..geometry.frame import Frame
from ..io.atomic import atomic_write_text
from ..raster import recommended_samples, stroke_width_px
from .curves_json import stage_label
from .context import ExportContext

__all__ = ["view_name", "svg_document", "write_svgs"]


def view_name(index: int, cam: Camera) -> str:
    """File stem of a view: ``view00_e05_a015`` (index, elevation, azimuth in degrees)."""
    return f"view{index:02d}_e{cam.elev:02.0f}_a{cam.azim:03.0f}"


def svg_document(curves: torch.Tensor, stages: Sequence[int], cam: Camera, width_px: float) -> str:
    """The SVG text of ``curves`` (N, 4, 3) (normalised frame) seen by ``cam``."""
    res = cam.res
    with torch.no_grad():
        uv, depth = project(evaluate(curves.detach().double(), recommended_samples(res)), [cam])
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<svg xmlns="http://www.w3.org/2000/svg" version="1.1" width="{res}" height="{res}" '
             f'viewBox="0 0 {res} {res}">',
             f"<title>WIR3D curves, elevation {cam.elev:g}, azimuth {cam.azim:g}</title>",
             f'<rect x="0" y="0" width="{res}" height="{res}" fill="#ffffff"/>',
             f'<g fill="none" stroke="#000000" stroke-width="{width_px:.4g}" stroke-linecap="round" '
             'stroke-linejoin="round">']
    for i in range(len(curves)):
        if not bool((depth[0, i] > 0).all()):
            continue  # behind the camera (never for the evaluation views)
        pts = uv[0, i].numpy()
        d = "M " + " L ".join(f"{x:.3f},{y:.3f}" for x, y in pts)
        label = stage_label(stages[i])
        lines.append(f'<path id="curve-{i:03d}" class={quoteattr(f"stage-{label}")} data-curve="{i}" '
                     f'data-stage={quoteattr(str(label))} d="{d}"/>')
    lines += ["</g>", "</svg>", ""]
    return "\n".join(lines)


def write_svgs(curves: torch.Tensor, stages: Sequence[int], frame: Frame, out_dir: Path,
               context: ExportContext | None = None) -> Path:
    """Write ``svg/<view>.svg`` for every novel view of the run's config; returns the ``svg`` folder."""
    cfg = context.config if context is not None else None
    radius = cfg.views.radius if cfg else 2.2
    fov = cfg.views.fov_deg if cfg else 60.0
    res = cfg.eval.res if cfg else 512
    width = stroke_width_px(res, cfg.render.line_width_at_512 if cfg else 3.0)
    folder = Path(out_dir) / "svg"
    folder.mkdir(parents=True, exist_ok=True)
    for i, cam in enumerate(novel_views(radius, fov, res)):
        atomic_write_text(folder / f"{view_name(i, cam)}.svg", svg_document(curves, stages, cam, width))
    return folder
