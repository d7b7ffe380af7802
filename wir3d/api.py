"""The Python API: one call abstracts a mesh and returns its curves.

::

    from wir3d import abstract

    result = abstract("spot.obj", preset="smoke", curves=20, out="results/spot-smoke")
    result.curves          # (N, 4, 3) float64 Bézier control points in the mesh file's coordinates
    result.metrics["line_f"], result.folder

It runs the same luigi task as ``wir3d abstract`` (``tasks.Abstract``, cached stages, local scheduler) in this
process; keyword arguments beyond the named ones are config keys (``stage1__iterations=400`` or
``**{"stage1.iterations": 400}``), validated like the presets. A mistake in the input raises the
:class:`~pipeline.errors.UserError` kind the command line prints (``InputError``, ``ConfigError``, ...) before
any work starts; a stage that fails raises :class:`RunError`. :func:`load_result` opens a result folder written
earlier.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.errors import ConfigError, UserError

__all__ = ["Result", "RunError", "abstract", "load_result", "overrides_text"]


class RunError(RuntimeError):
    """A run that did not finish (a stage failed; the log above says which and why)."""


@dataclass(frozen=True)
class Result:
    """A finished result folder.

    Attributes:
        folder: the result folder (``curves.json``, ``metrics.json``, ``report.html``, the exports).
        curves: (N, 4, 3) float64 cubic Bézier control points in the mesh file's own coordinates.
        stages: (N,) the stage that made each curve (1, 2; 3 for a refinement's curves).
        texture: (N,) True for a texture stroke.
        metrics: ``metrics.json`` (``line_f``, ``coverage``, ``n_curves``, ``warnings``, ...).
    """

    folder: Path
    curves: np.ndarray
    stages: np.ndarray
    texture: np.ndarray
    metrics: dict = field(default_factory=dict)

    @property
    def warnings(self) -> list[str]:
        """The run's repairs and fallbacks (``wir3d: warning:`` lines)."""
        return list(self.metrics.get("warnings") or [])

    def __repr__(self) -> str:
        return f"Result({str(self.folder)!r}, {len(self.curves)} curves)"


def load_result(folder: str | Path) -> Result:
    """Open a result folder written by ``abstract`` / ``wir3d abstract`` (or ``wir3d refine``).

    Raises:
        InputError: no readable ``curves.json`` there.
    """
    from pipeline.export.curves_json import read_curves_json
    from pipeline.geometry.frame import Frame

    folder = Path(folder)
    _, stages, doc = read_curves_json(folder / "curves.json")
    pts = np.asarray([c["points"] for c in doc["curves"]], dtype=np.float64).reshape(-1, 4, 3)
    texture = np.asarray([bool(c.get("texture", False)) for c in doc["curves"]], dtype=bool)
    try:
        metrics = json.loads((folder / "metrics.json").read_text())
    except (OSError, json.JSONDecodeError):
        metrics = {}
    return Result(folder=folder, curves=Frame.from_dict(doc["normalization"]).to_original(pts), stages=stages,
                  texture=texture, metrics=metrics)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_toml_value(v) for v in value) + "]"
    return json.dumps(str(value))


def overrides_text(overrides: dict[str, Any]) -> str:
    """Config overrides -> the text of ``--set`` (``"stage1.iterations=400 run.encoder=\\"lines\\""``); a key
    may be written with ``__`` for the dot (``stage1__iterations``).

    Raises:
        ConfigError: a value ``--set`` cannot carry (a string with spaces or commas).
    """
    from pipeline.config import parse_overrides

    items = {k.replace("__", "."): v for k, v in overrides.items()}
    text = " ".join(f"{k}={_toml_value(v)}" for k, v in items.items())
    try:
        back = parse_overrides(text)
    except ConfigError:
        back = {}
    for k, v in items.items():
        if k not in back or back[k] != (list(v) if isinstance(v, tuple) else v):
            raise ConfigError(f"override {k}={v!r} cannot be passed as a config override (a string with spaces "
                              f"or commas); set it in a preset file instead")
    return text


def abstract(mesh: str | Path, preset: str = "cpu", curves: int | None = None, out: str | Path | None = None, *,
             seed: int | None = None, up: str | None = None, encoder: str | None = None,
             keypoints: str | Path | None = None, workers: int = 2, scheduler: str | None = None,
             quiet: bool = False, **overrides: Any) -> Result:
    """Abstract ``mesh`` into curves (``wir3d abstract``; a finished result with the same inputs is reused).

    Args:
        mesh: OBJ / PLY / OFF / STL / GLB / GLTF file.
        preset: a preset of ``configs/``.
        curves: the abstraction level: the most curves the result holds (``run.n_curves``; None: the preset's, 40
            in ``cpu``).
        out: the result folder (default ``results/<mesh stem>/`` in the current folder).
        seed, up, encoder, keypoints: as ``--seed``, ``--up``, ``--encoder``, ``--keypoints``.
        workers: stages run at once; scheduler: ``HOST:PORT`` of a luigid (default: the local scheduler).
        quiet: no progress or stage lines (warnings still print).
        **overrides: config keys, ``stage1__iterations=400`` or ``**{"stage1.iterations": 400}``.

    Raises:
        UserError: the kind ``wir3d abstract`` prints as ``wir3d: error: ...``, before any work starts.
        RunError: a stage failed.
    """
    from .runner import build, configure, quiet_env

    if curves is not None:
        overrides["run.n_curves"] = int(curves)
    configure(workers, scheduler)
    import luigi.task_register

    import tasks

    luigi.task_register.Register.clear_instance_cache()  # a task made earlier holds the checks of then
    task = tasks.Abstract(mesh=str(mesh), preset=preset, out="" if out is None else str(out),
                          seed=-1 if seed is None else int(seed), encoder=encoder or "",
                          keypoints="" if keypoints is None else str(keypoints), set=overrides_text(overrides),
                          up=up or "")
    if isinstance(task.resolved, UserError):
        raise task.resolved
    with quiet_env(quiet):
        status, result = build(task, workers, scheduler)
    if status != 0:
        raise RunError(f"wir3d: the run of {mesh} did not finish (exit status {status}): "
                       f"{getattr(result, 'one_line_summary', '')}")
    return load_result(task.out_dir())
