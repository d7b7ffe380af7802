"""Result exports, one module per format behind one table (like trimesh's ``exchange/export.py``).

:data:`EXPORTERS` maps a name in the result folder to its writer
``write(curves (N, 4, 3) normalised, stages (N,), frame, out_dir, context) -> Path | None``
(``context``: an :class:`~pipeline.export.context.ExportContext` with the run's config and stage
folders; ``frame``: the :class:`~pipeline.geometry.frame.Frame` of the mesh). Every format is written in
the original mesh coordinates (``frame.to_original``). Adding a format is one module and
one entry. ``curves.json`` is written last by :func:`export_result`: a result folder whose
``curves.json`` exists is complete.

===================  ====================================================================================
``curves.obj``       sampled polylines, OBJ ``l`` elements (:mod:`.polylines`)
``curves.ply``       sampled polylines, PLY edges (:mod:`.polylines`)
``svg``              ``svg/<view>.svg`` per novel view: a group per stroke kind, hidden parts apart (:mod:`.svg`)
``turntable.mp4``    the turntable GIF's frames as H.264 (:mod:`.video`)
``curves.blend``     Blender 5 scene: tube curves, mesh, camera, turntable animation (:mod:`.blend`)
``viewer.html``      self-contained three.js viewer with live curve-handle deformation (:mod:`.viewer`)
``curves.json``      the interchange format, normalised frame + normalisation (:mod:`.curves_json`)
===================  ====================================================================================
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import torch

from ..geometry.frame import Frame
from . import blend, curves_json, polylines, svg, video, viewer
from .context import ExportContext, discover_context

__all__ = ["EXPORTERS", "ExportContext", "export_result"]

Writer = Callable[..., "Path | None"]

EXPORTERS: dict[str, Writer] = {
    "curves.obj": polylines.write_obj,
    "curves.ply": polylines.write_ply,
    "svg": svg.write_svgs,
    "turntable.mp4": video.write_turntable_mp4,
    "curves.blend": blend.write_blend,
    "viewer.html": viewer.write_viewer,
    "curves.json": curves_json.write_result,
}


def export_result(curves: torch.Tensor, stages: Sequence[int], frame: Frame, out_dir: Path,
                  formats: Sequence[str] | None = None, *,
                  context: ExportContext | None = None, cfg=None, folders: dict[str, Path] | None = None
                  ) -> list[Path]:
    """Write every format of :data:`EXPORTERS` (or ``formats``) into ``out_dir``; ``curves.json`` last.

    Args:
        curves: (N, 4, 3) normalised frame; stages: (N,) stage numbers; frame: the normalisation.
        context: what the exporters may read besides the curves; built from ``cfg`` and ``folders``
            (the stage folders by name) when given, else rebuilt from the result folder
            (:func:`~pipeline.export.context.discover_context`).

    Returns:
        the written paths (formats that had nothing to write are left out).
    """
    out_dir = Path(out_dir)
    if context is None:
        context = ExportContext(cfg=cfg, folders=dict(folders)) if (cfg is not None or folders) \
            else discover_context(out_dir)
    names = list(formats or EXPORTERS)
    unknown = [n for n in names if n not in EXPORTERS]
    if unknown:
        raise ValueError(f"unknown export format(s) {unknown}; known: {list(EXPORTERS)}")
    names.sort(key=lambda n: n == "curves.json")
    last = [n for n in names if n == "curves.json"]
    rest = [n for n in names if n != "curves.json"]
    # the formats are independent files: written side by side (the .blend waits on its Blender process while
    # the others run), then curves.json, which marks the folder complete
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=max(1, len(rest))) as pool:
        futures = [pool.submit(EXPORTERS[n], curves, stages, frame, out_dir, context) for n in rest]
        written = [f.result() for f in futures]
    written += [EXPORTERS[n](curves, stages, frame, out_dir, context) for n in last]
    return [p for p in written if p is not None]
