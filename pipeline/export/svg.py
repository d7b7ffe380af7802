"""``svg/<view>.svg``: the curves seen from each novel view (the 24 evaluation views of metrics.md), for
illustrators.

Each file is a ``res`` x ``res`` page (row 0 at the top, as in the images) with two Inkscape layers, each a
``<g>`` with one sub-layer per stroke kind (stage I, stage II, texture strokes, refine; always all four, in
that order, empty where a result has none), stroked in the viewer's colours
(:data:`pipeline.export.context.STAGE_COLORS`, :data:`~pipeline.export.context.TEXTURE_COLOR`)::

    <g id="hidden" class="hidden">        the parts the surface hides: thinner, lighter, dashed; drawn first,
      <g id="hidden-stage-1"> ...          so beneath every visible stroke; delete the layer to drop them
      <g id="hidden-stage-2">, <g id="hidden-texture">, <g id="hidden-refine">
    <g id="visible" class="visible">     the visible parts, the rendered stroke width
      <g id="stage-1">, <g id="stage-2">, <g id="texture">, <g id="refine">

A curve is split into its visible and hidden runs (:func:`pipeline.export.svg_paths.visibility_runs`: the
metrics' hidden-sample test against the cleaned mesh, at :data:`SVG_HIDDEN_MARGIN`) and each run is one
``<path>`` of cubic segments within 0.25 px of the projected curve where a cubic fits, a polyline where none
does (:func:`pipeline.export.svg_paths.fit_segments`). Every path carries ``data-curve`` (the curve's index in
``curves.json``), ``data-stage`` (1, 2 or refine, as in ``curves.json``), ``data-kind`` (the group id without
``hidden-``), ``data-hidden``, ``data-t`` (the run's parameter interval ``a b`` on the curve) and the classes
``stage-<stage>`` (plus ``texture`` for a texture stroke) and ``visible`` / ``hidden``. Without the cleaned
mesh (not in the cache) every part counts as visible.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence
from xml.sax.saxutils import quoteattr

import numpy as np
import torch

from ..errors import warn
from ..geometry.cameras import Camera, novel_views, project
from ..geometry.curves import evaluate
from ..geometry.frame import Frame
from ..io.atomic import atomic_write_text
from ..raster import recommended_samples, stroke_width_px
from .context import STAGE_COLORS, STAGE_NAMES, TEXTURE_COLOR, TEXTURE_GROUP, TEXTURE_NAME, ExportContext, display_groups
from .curves_json import STAGE_REFINE, file_order, stage_label
from .svg_paths import fit_segments, path_data, start_point, visibility_runs

__all__ = ["KINDS", "SVG_HIDDEN_MARGIN", "HIDDEN_STYLE", "view_name", "svg_document", "write_svgs"]

#: the stroke kinds in drawing order: display group (:func:`~pipeline.export.context.display_groups`) ->
#: (group id, name, colour)
KINDS: dict[str, tuple[str, str, str]] = {
    "1": ("stage-1", STAGE_NAMES[1], STAGE_COLORS[1]),
    "2": ("stage-2", STAGE_NAMES[2], STAGE_COLORS[2]),
    TEXTURE_GROUP: ("texture", TEXTURE_NAME, TEXTURE_COLOR),
    str(STAGE_REFINE): ("refine", STAGE_NAMES[STAGE_REFINE], STAGE_COLORS[STAGE_REFINE]),
}
#: a curve part counts as hidden when the surface is this far (normalised units) in front of it: the
#: turntable's margin (:data:`pipeline.export.turntable.TURNTABLE_MARGIN`), since strokes on a silhouette
#: graze the surface and the metric's 0.01 would break them into dashes
SVG_HIDDEN_MARGIN = 0.04
#: the hidden parts' look: this fraction of the stroke width, this opacity, dashes of (dash, gap) widths
HIDDEN_STYLE = {"width": 0.5, "opacity": 0.45, "dash": (2.0, 2.0)}
_INKSCAPE = "http://www.inkscape.org/namespaces/inkscape"


def view_name(index: int, cam: Camera) -> str:
    """File stem of a view: ``view00_e05_a015`` (index, elevation, azimuth in degrees)."""
    return f"view{index:02d}_e{cam.elev:02.0f}_a{cam.azim:03.0f}"


def _layer(gid: str, label: str, attrs: str) -> str:
    return f'<g id="{gid}" inkscape:groupmode="layer" inkscape:label={quoteattr(label)} {attrs}>'


def svg_document(curves: torch.Tensor, stages: Sequence[int], cam: Camera, width_px: float, *,
                 groups: Sequence[str] | None = None, scene: Any = None, margin: float = SVG_HIDDEN_MARGIN,
                 index: Sequence[int] | None = None) -> str:
    """The SVG text of ``curves`` (N, 4, 3) (normalised frame) seen by ``cam``.

    Args:
        stages: (N,) stage numbers; groups: (N,) display groups (default: the stage numbers, no texture
            strokes); scene: the cleaned mesh's ``RaycastingScene`` (None: no part hidden);
        index: (N,) each curve's index in ``curves.json`` (``data-curve``; default 0..N-1).
    """
    res = cam.res
    groups = [str(int(s)) for s in stages] if groups is None else [str(g) for g in groups]
    index = list(range(len(curves))) if index is None else [int(i) for i in index]
    c = curves.detach().double()
    with torch.no_grad():
        _, depth = project(evaluate(c, recommended_samples(res)), [cam])
    P = c.numpy()
    front = [i for i in range(len(P)) if bool((depth[0, i] > 0).all())]  # none behind the camera in the novel views
    runs = visibility_runs(P[front], cam, scene, margin, recommended_samples(res))
    kinds = dict(KINDS)
    for g in groups:
        kinds.setdefault(g, (f"stage-{g}", f"stage {g}", "#000000"))
    paths: dict[tuple[bool, str], list[str]] = {(h, g): [] for h in (True, False) for g in kinds}
    for i, curve_runs in zip(front, runs):
        label = stage_label(stages[i])
        cls = f"stage-{label}" + (" texture" if groups[i] == TEXTURE_GROUP else "")
        for k, (a, b, hidden) in enumerate(curve_runs):
            d = path_data(start_point(P[i], a, cam), fit_segments(P[i], a, b, cam))
            side = "hidden" if hidden else "visible"
            paths[(hidden, groups[i])].append(
                f'<path id="curve-{index[i]:03d}-{k}" class={quoteattr(f"{cls} {side}")} data-curve="{index[i]}" '
                f'data-stage={quoteattr(str(label))} data-kind="{kinds[groups[i]][0]}" '
                f'data-hidden="{str(hidden).lower()}" data-t="{a:.5f} {b:.5f}" d="{d}"/>')
    hw = HIDDEN_STYLE["width"] * width_px
    dash = " ".join(f"{x * hw:.3g}" for x in HIDDEN_STYLE["dash"])
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<svg xmlns="http://www.w3.org/2000/svg" xmlns:inkscape="{_INKSCAPE}" version="1.1" '
             f'width="{res}" height="{res}" viewBox="0 0 {res} {res}">',
             f"<title>WIR3D curves, elevation {cam.elev:g}, azimuth {cam.azim:g}</title>",
             f'<rect id="paper" x="0" y="0" width="{res}" height="{res}" fill="#ffffff"/>']
    for hidden, (gid, label, attrs) in (
            (True, ("hidden", "hidden parts", f'class="hidden" fill="none" stroke-width="{hw:.4g}" '
                    f'stroke-opacity="{HIDDEN_STYLE["opacity"]:g}" stroke-dasharray="{dash}" '
                    'stroke-linecap="butt" stroke-linejoin="round"')),
            (False, ("visible", "visible parts", f'class="visible" fill="none" stroke-width="{width_px:.4g}" '
                     'stroke-linecap="round" stroke-linejoin="round"'))):
        lines.append(_layer(gid, label, attrs))
        for g, (kid, name, colour) in kinds.items():
            sub = f"hidden-{kid}" if hidden else kid
            lines.append("  " + _layer(sub, f"{name}, hidden" if hidden else name, f'stroke="{colour}"'))
            lines += ["    " + p for p in paths[(hidden, g)]]
            lines.append("  </g>")
        lines.append("</g>")
    lines += ["</svg>", ""]
    return "\n".join(lines)


def _scene(context: ExportContext | None):
    """The cleaned mesh's ray-casting scene, or None (with a warning when a context was given)."""
    clean = context.folder("clean") if context is not None else None
    if clean is None or not (clean / "mesh.npz").is_file():
        if context is not None:
            warn("svg: the cleaned mesh is not in the cache; no curve part is drawn as hidden")
        return None
    from ..geometry.distance import raycasting_scene

    with np.load(clean / "mesh.npz") as d:  # the full cleaned mesh, as the visible-line metrics use
        return raycasting_scene(d["vertices"], d["faces"])


def write_svgs(curves: torch.Tensor, stages: Sequence[int], frame: Frame, out_dir: Path,
               context: ExportContext | None = None) -> Path:
    """Write ``svg/<view>.svg`` for every novel view of the run's config; returns the ``svg`` folder."""
    cfg = context.config if context is not None else None
    radius = cfg.views.radius if cfg else 2.2
    fov = cfg.views.fov_deg if cfg else 60.0
    res = cfg.eval.res if cfg else 512
    width = stroke_width_px(res, cfg.render.line_width_at_512 if cfg else 3.0)
    groups = display_groups(stages, context)
    index = np.empty(len(stages), dtype=np.int64)
    index[file_order(stages)] = np.arange(len(stages))
    scene = _scene(context)
    folder = Path(out_dir) / "svg"
    folder.mkdir(parents=True, exist_ok=True)
    for i, cam in enumerate(novel_views(radius, fov, res)):
        text = svg_document(curves, stages, cam, width, groups=groups, scene=scene, index=index.tolist())
        atomic_write_text(folder / f"{view_name(i, cam)}.svg", text)
    return folder
