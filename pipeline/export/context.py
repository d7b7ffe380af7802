"""What an exporter may need besides the curves: the run's config and the cached stage folders.

:class:`ExportContext` is the optional last argument of every exporter. ``Abstract`` (through
:func:`pipeline.stages.finalize.finalize`) and ``Refine`` pass one; without it
:func:`discover_context` rebuilds it from the result folder itself (``config.toml`` and the mesh named in
``metrics.json`` give the cache keys of the ``clean`` / ``render_*`` stages, whose folders are used when
they exist). Exports are in the *original* mesh coordinates: ``original = R.T (normalised * scale + center)``
(:meth:`pipeline.geometry.frame.Frame.to_original`; ``R`` turns the file's up axis to +Y).
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from ..checks import check_shape
from ..config.schema import Config
from ..geometry.frame import Frame
from .curves_json import STAGE_REFINE

__all__ = ["ExportContext", "discover_context", "to_original", "STAGE_COLORS", "STAGE_NAMES",
           "TEXTURE_GROUP", "TEXTURE_NAME", "TEXTURE_COLOR", "display_groups", "run_config"]

#: display colour of each stage's curves (viewer, Blender materials): stage I blue, II orange, refine green
STAGE_COLORS: dict[int, str] = {1: "#2f6fd6", 2: "#e4572e", STAGE_REFINE: "#2ca02c"}
#: display name of each stage
STAGE_NAMES: dict[int, str] = {1: "stage I", 2: "stage II", STAGE_REFINE: "refine"}
#: the viewer's group of stage II's texture strokes (``"texture": true`` in curves.json), its name and colour
TEXTURE_GROUP, TEXTURE_NAME, TEXTURE_COLOR = "texture", "texture strokes", "#8e44ad"


def display_groups(stages: Sequence[int], context: "ExportContext | None" = None) -> list[str]:
    """The display group of each curve (the viewer's toggles, the .blend's materials): its stage, or
    :data:`TEXTURE_GROUP` for a texture stroke (the context's per-curve ``texture`` field)."""
    extra = (context.curve_extra if context is not None else None) or [{}] * len(stages)
    return [TEXTURE_GROUP if e.get("texture") else str(int(s)) for s, e in zip(stages, extra)]


@dataclass
class ExportContext:
    """Inputs of the exporters beyond (curves, stages, frame, out_dir).

    Attributes:
        cfg: the run's config (cameras of the SVG views and the turntable, stroke width, skinning
            settings); None = the schema defaults.
        folders: cached stage folders by stage name; the exporters read ``clean`` (``mesh.npz``,
            ``render_mesh.npz``, ``texture.png``).
        doc_extra: more top-level fields of ``curves.json`` (a refinement's ``keypoints``).
        curve_extra: more fields per curve of ``curves.json``, in the order of the curves.
    """

    cfg: Config | None = None
    folders: dict[str, Path] = field(default_factory=dict)
    doc_extra: dict = field(default_factory=dict)
    curve_extra: list[dict] | None = None

    @property
    def config(self) -> Config:
        return self.cfg if self.cfg is not None else Config()

    def folder(self, name: str) -> Path | None:
        p = self.folders.get(name)
        return Path(p) if p is not None and Path(p).is_dir() else None


def to_original(points: torch.Tensor | np.ndarray, frame: Frame) -> np.ndarray:
    """(..., 3) normalised-frame points -> float64 original mesh coordinates (``frame.to_original``)."""
    check_shape(points, ["*", "3"], "points")
    return frame.to_original(points)


def run_config(result_dir: Path) -> Config | None:
    """The config saved in a result folder (``config.toml``), or None if absent or unreadable."""
    p = Path(result_dir) / "config.toml"
    if not p.is_file():
        return None
    try:
        return Config.from_dict(tomllib.loads(p.read_text()))
    except Exception:  # a hand-edited or older config: the exports fall back to the defaults
        return None


def discover_context(result_dir: Path) -> ExportContext:
    """An :class:`ExportContext` rebuilt from a result folder (its config and the cache folders it used).

    Stage folders that are not in the cache (or a mesh that is gone) are simply left out; the exporters
    that need them then say so.
    """
    result_dir = Path(result_dir)
    cfg = run_config(result_dir)
    ctx = ExportContext(cfg=cfg)
    source = ""
    for name, path in ((".wir3d-run.json", ("mesh",)), ("metrics.json", ("mesh", "source"))):
        try:
            value = json.loads((result_dir / name).read_text())
            for k in path:
                value = value[k]
        except (OSError, KeyError, TypeError, json.JSONDecodeError):
            continue
        if isinstance(value, str) and value:
            source = value
            break
    if cfg is None or not source or not Path(source).is_file():
        return ctx
    from ..io.cache import stage_folder
    from ..mesh.load import mesh_content_hash
    from ..stages import STAGES
    from ..stages.registry import stage_keys

    mesh_hash = mesh_content_hash(source)
    names = ("clean", "render_turntable", "render_novel", "render_train")
    keys = stage_keys(STAGES, cfg, {"mesh": mesh_hash}, names)
    ctx.folders = {n: stage_folder(mesh_hash, n, keys[n]) for n in names if stage_folder(mesh_hash, n, keys[n]).is_dir()}
    return ctx
