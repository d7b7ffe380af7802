"""A finished result folder, opened for the applications (``Refine``, ``Deform``).

A result folder (written by ``Abstract`` or ``Refine``) holds ``curves.json`` (curves + normalisation),
``config.toml`` (the resolved config), ``metrics.json`` (the encoders used, the mesh's path) and
``.wir3d-run.json`` (the run's key and mesh). From those the cache folders of the run's ``clean`` and
``render_*`` stages are found again (their keys depend only on the config and the mesh content), so an
application reuses the run's cleaned mesh and renders, and recomputes them if the cache was cleared.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from ..config.schema import Config
from ..errors import ConfigError, InputError
from ..export.curves_json import read_curves_json
from ..geometry.frame import Frame

__all__ = ["RunResult", "open_result"]


@dataclass
class RunResult:
    """What an application needs from a result folder.

    Attributes:
        folder: the result folder.
        curves: (N, 4, 3) float32 curves in the normalised frame.
        stages: (N,) stage numbers (1, 2, 3 = refine).
        doc: the ``curves.json`` document.
        center, scale: the normalisation (``frame`` adds the rotation of the file's up axis).
        cfg: the run's config.
        metrics: the run's ``metrics.json`` (may be empty).
        mesh: path of the run's mesh file.
        key: the run's key (``.wir3d-run.json``; "" if absent).
    """

    folder: Path
    curves: torch.Tensor
    stages: np.ndarray
    doc: dict
    center: list[float]
    scale: float
    cfg: Config
    metrics: dict = field(default_factory=dict)
    mesh: str = ""
    key: str = ""

    @property
    def frame(self) -> Frame:
        """The map between the normalised frame and the mesh file's coordinates (``curves.json``'s
        ``normalization``: centre, scale and the up-axis rotation if any)."""
        return Frame(np.asarray(self.center, np.float64), self.scale, self.doc["normalization"].get("rotation"))

    @cached_property
    def mesh_hash(self) -> str:
        from ..mesh.load import mesh_content_hash

        return mesh_content_hash(self.mesh)

    def encoder(self, stage: int = 2) -> str:
        """The encoder mode the run's stage actually used (``lines``, ``clip``, ``clip-random``)."""
        used = [self.metrics.get(f"encoder_stage{s}") for s in (stage, 1)]
        for e in used:
            if e and e != "none":
                return str(e)
        return "lines" if self.cfg.run.encoder == "auto" else self.cfg.run.encoder

    def externals(self) -> dict[str, str]:
        """The externals of the run's stages (keypoints left out: no stage used here claims them)."""
        return {"mesh": self.mesh_hash, "keypoints": "", "encoder_stage1": self.encoder(1),
                "encoder_stage2": self.encoder(2)}

    def stage_task_params(self) -> dict[str, str]:
        """Parameters of the run's stage tasks (``tasks.TASKS[name](**params)``)."""
        return {"mesh": self.mesh, "config": self.cfg.to_json(),
                "externals": json.dumps(self.externals(), sort_keys=True), "keypoints": ""}

    def stage_folder(self, name: str) -> Path:
        """The cache folder of the run's stage ``name`` (it may not exist)."""
        from ..io.cache import stage_folder
        from ..stages import STAGES
        from ..stages.registry import stage_keys

        keys = stage_keys(STAGES, self.cfg, self.externals(), (name,))
        return stage_folder(self.mesh_hash, name, keys[name])

    def made_folder(self, name: str) -> Path:
        """The cache folder of stage ``name`` this result was made from: the inputs each stage folder recorded
        (``stage_info.json``), followed from the run's final stage (its key in ``.wir3d-run.json``), so a
        benchmark finds a result's renders after the code changed their keys; :meth:`stage_folder` where the
        chain is gone."""
        from ..io.cache import stage_folder
        from ..stages import FINAL
        from ..stages.registry import STAGE_INFO

        todo, seen = [(FINAL, self.key)] if self.key else [], set()
        while todo:
            stage, key = todo.pop()
            folder = stage_folder(self.mesh_hash, stage, key)
            if stage == name and folder.is_dir():
                return folder
            if (stage, key) in seen:
                continue
            seen.add((stage, key))
            todo += list(_json(folder / STAGE_INFO).get("inputs", {}).items())
        return self.stage_folder(name)


def _json(path: Path) -> dict:
    try:
        d = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return {}
    return d if isinstance(d, dict) else {}


def open_result(path: str | Path, option: str = "--run") -> RunResult:
    """Open a result folder, checking what the applications need.

    Raises:
        InputError: not a folder, no ``curves.json`` / ``config.toml``, unreadable files, or the run's
            mesh file is gone.
    """
    folder = Path(path).expanduser()
    if not folder.is_dir():
        what = "does not exist" if not folder.exists() else "is not a folder"
        raise InputError(f"{option} {path} {what}; give a result folder written by Abstract")
    if not (folder / "curves.json").is_file():
        raise InputError(f"{option} {path} is not a WIR3D result folder (no curves.json); run Abstract first")
    curves, stages, doc = read_curves_json(folder / "curves.json")
    toml = folder / "config.toml"
    if not toml.is_file():
        raise InputError(f"{option} {path} has no config.toml; give a result folder written by Abstract")
    try:
        cfg = Config.from_dict(tomllib.loads(toml.read_text()))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError, ConfigError) as e:
        raise InputError(f"{toml} is not a valid config: {e}") from None
    metrics = _json(folder / "metrics.json")
    marker = _json(folder / ".wir3d-run.json")
    mesh = marker.get("mesh") or (metrics.get("mesh") or {}).get("source") or ""
    if not mesh:
        raise InputError(f"{option} {path}: the result does not say which mesh it came from (.wir3d-run.json)")
    if not Path(mesh).is_file():
        raise InputError(f"{option} {path}: the run's mesh {mesh} is gone; the applications need it")
    norm = doc["normalization"]
    return RunResult(folder=folder, curves=curves, stages=stages, doc=doc, center=[float(x) for x in norm["center"]],
                     scale=float(norm["scale"]), cfg=cfg, metrics=metrics, mesh=str(mesh),
                     key=str(marker.get("key", "")))
