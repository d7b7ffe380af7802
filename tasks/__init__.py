"""Thin luigi tasks derived from the stage registry (``pipeline.stages.STAGES``), plus ``Abstract``.

The ``wir3d`` command and the Python API (``wir3d``) build these tasks and run them from any folder; the plain
luigi entry point stays (from the repo root; ``luigi.cfg`` selects the local scheduler and non-zero exit codes)::

    luigi --module tasks Abstract --mesh ../shared/meshes/spot/spot.obj [--preset cpu] [--out DIR] [--seed N]
          [--curves N] [--encoder auto|clip|lines|clip-random] [--keypoints FILE] [--set "stage1.iterations=400 ..."]
          [--up x|y|z|-x|-y|-z]   (the file's up axis, mesh.up; a negative one as --up=-z)

One task class per registered stage (``CleanMesh``, ``RenderTrain``, ``StageI``, ...): its ``requires()``
are the stage's inputs, its output is the stage folder ``<cache>/<mesh hash>/<stage>-<key>/``, written
through a temporary folder renamed when complete, so a killed run never leaves an output that looks
finished and a rerun resumes at the first missing stage (optimisation stages also from their checkpoint).
"""

from __future__ import annotations

import json
import os
import time
import types
from functools import cached_property
from pathlib import Path

import luigi

from pipeline.config import Config, load_config, parse_overrides
from pipeline.errors import InputError, OutputError, UserError
from pipeline.io.atomic import atomic_dir, atomic_write_json, remove_stale_temporaries
from pipeline.io.cache import safe_name, stage_folder
from pipeline.stages import FINAL, STAGES, keys_for
from pipeline.stages.registry import StageContext, run_stage

from ._console import StageProgress, say, stage_console
from ._logging import setup_logging

setup_logging()

_T0 = time.perf_counter()
_STARTED = time.time()  # epoch seconds: the stages that started after it ran in this run
#: help of the ``--up`` parameter (Abstract, Batch); each parameter's description is its row of the README's table
#: and its ``wir3d --help`` line
UP_HELP = ("the file's up axis, x y z -x -y -z (mesh.up, default y; many STL / CAD files are z-up; write --up=-z): "
           "it is turned to +Y before normalising, so the views orbit it (a scan whose ground plane is still tilted "
           "5-45° is levelled: mesh.ground_share); every export stays in the file's own coordinates")
SET_HELP = 'override any config key, e.g. --set "stage1.iterations=400 render.hidden_lines=false"'
PRESET_HELP = "a preset: a file in configs/, e.g. cpu (the default), smoke, paper"


def _workers() -> int:
    """luigi's ``--workers`` (command line or ``[core] workers`` of luigi.cfg, 2 there)."""
    try:
        return max(1, int(luigi.interface.core().workers))
    except Exception:  # outside a luigi run (library use, tests)
        return max(1, luigi.configuration.get_config().getint("core", "workers", 1))


def _cores_per_worker() -> int:
    """Cores per luigi worker: the cores divided by the workers."""
    return max(1, (os.cpu_count() or 1) // _workers())


#: luigi runs the pending stage of highest priority first: the chain to the curves, then the renders that
#: only the evaluation needs, so that with 2 workers those renders run beside the optimisation
PRIORITY = {"clean": 100, "render_train": 90, "evidence": 80, "keypoints": 80, "sdf": 80, "stage1": 70,
            "stage2": 60, "select": 50, "polish": 40, "strokes": 35, "pool": 30, "render_novel": 20, "render_turntable": 10, "eval": 0}
#: stages on the way to the first optimisation with nothing useful beside them: they take every core (luigi
#: resource ``cores``, which luigi.cfg's [resources] or this module sets to the machine's cores)
ALL_CORES = ("clean", "render_train")


def _local_scheduler() -> bool:
    try:
        return bool(luigi.interface.core().local_scheduler)
    except Exception:
        return _LUIGI_CONFIG.getboolean("core", "local_scheduler", True)


def _cores(stage_name: str) -> int:
    return (os.cpu_count() or 1) if stage_name in ALL_CORES else _cores_per_worker()


_LUIGI_CONFIG = luigi.configuration.get_config()
if not _LUIGI_CONFIG.has_option("resources", "cores"):
    if not _LUIGI_CONFIG.has_section("resources"):
        _LUIGI_CONFIG.add_section("resources")
    _LUIGI_CONFIG.set("resources", "cores", str(os.cpu_count() or 1))


def _threads(cfg: Config) -> int:
    """Torch threads: ``run.threads`` or, when 0, the cores divided by the luigi workers."""
    return cfg.run.threads if cfg.run.threads > 0 else _cores_per_worker()


#: modules that several stage processes import, each costing a second or more: luigi forks one process per
#: stage, so they are imported once in the scheduling process (before the first pending stage runs) and every
#: stage inherits them (torch._dynamo comes in with the first torch.optim.Adam: 1.4 s; open3d 0.6 s)
WARM_MODULES = ("torch._dynamo", "open3d", "scipy.spatial", "scipy.ndimage", "skimage.feature", "trimesh")


def warm_imports() -> None:
    """Import :data:`WARM_MODULES` (once; no torch operation runs, so no thread pool exists before the fork)."""
    import importlib

    for name in WARM_MODULES:
        importlib.import_module(name)


class StageTask(luigi.Task):
    """A registered stage of one mesh. ``config`` is the resolved config as JSON, ``externals`` the JSON of
    the values from outside the config (mesh hash, keypoint hash, encoders actually used)."""

    mesh = luigi.Parameter()
    config = luigi.Parameter()
    externals = luigi.Parameter()
    keypoints = luigi.Parameter(default="")

    stage_name = ""

    @cached_property
    def cfg(self) -> Config:
        return Config.from_json(self.config)

    @cached_property
    def ext(self) -> dict[str, str]:
        return json.loads(self.externals)

    @cached_property
    def keys(self) -> dict[str, str]:
        return keys_for(self.cfg, self.ext)

    @property
    def stage(self):
        return STAGES[self.stage_name]

    @property
    def priority(self) -> int:  # type: ignore[override]
        return PRIORITY.get(self.stage_name, 0)

    @property
    def resources(self) -> dict[str, int]:  # type: ignore[override]
        # the local scheduler knows this machine's cores (set above); a central luigid counts its own
        # resources (an unknown one is 1), so there the stages take none and luigid's --workers decide
        return {"cores": _cores(self.stage_name)} if _local_scheduler() else {}

    def folder(self) -> Path:
        return stage_folder(self.ext["mesh"], self.stage_name, self.keys[self.stage_name])

    def requires(self):
        return {name: TASKS[name](**self._common()) for name in self.stage.input_names(self.cfg)}

    def output(self):
        return luigi.LocalTarget(str(self.folder()))

    def complete(self) -> bool:
        done = super().complete()
        if not done:  # called by the scheduling process: there is work, and it will run in forked processes
            warm_imports()
        return done

    def __repr__(self) -> str:  # the config JSON is long; the cache key identifies it
        return f"{type(self).__name__}({Path(self.mesh).name}, {self.folder().name})"

    def _common(self) -> dict:
        return {"mesh": self.mesh, "config": self.config, "externals": self.externals, "keypoints": self.keypoints}

    def _status(self, msg: str) -> None:
        try:
            self.set_status_message(msg)
        except Exception:  # status is cosmetic; never fail a stage because of it
            pass

    def _progress(self, done: int, total: int, parts: dict) -> None:
        if "total" in parts:  # an optimisation (the renders report images, no loss): the live progress line
            self._status(f"iteration {done}/{total} loss {parts['total']:.4f}")
            self._bar(done, total, parts)
        self.set_progress_percentage(int(100 * done / max(total, 1)))

    def run(self) -> None:
        import torch

        stage = self.stage
        final = self.folder()
        remove_stale_temporaries(final.parent)
        torch.set_num_threads(_threads(self.cfg))
        say(f"{stage.title} ({Path(self.mesh).name})")
        inputs = {name: Path(t.path) for name, t in self.input().items()}
        ckpt = final.parent / f"{final.name}.ckpt" if stage.checkpointed else None
        self._bar = StageProgress(f"{stage.title} ({Path(self.mesh).name})")
        with stage_console(), atomic_dir(final) as tmp:
            ctx = StageContext(cfg=self.cfg, out=tmp, inputs=inputs, mesh=self.mesh, keypoints=self.keypoints,
                               externals=self.ext, key=self.keys[self.stage_name], checkpoint=ckpt,
                               threads=_threads(self.cfg), cores=_cores(self.stage_name), log=self._status,
                               progress=self._progress)
            try:
                run_stage(stage, ctx, {name: self.keys[name] for name in inputs})
            finally:
                self._bar.close()
        if ckpt is not None:
            ckpt.unlink(missing_ok=True)


def _task_class(stage) -> type:
    doc = f"Stage '{stage.name}' ({stage.title}); see pipeline.stages."
    return types.new_class(stage.task, (StageTask,), {},
                           lambda ns: ns.update({"stage_name": stage.name, "__doc__": doc, "__module__": __name__}))


#: one luigi task class per registered stage, by stage name
TASKS: dict[str, type] = {name: _task_class(st) for name, st in STAGES.items()}
globals().update({cls.__name__: cls for cls in TASKS.values()})


class InvalidInput(luigi.Task):
    """Stands in for the pipeline when the input cannot be used; fails with one clear line."""

    message = luigi.Parameter()
    kind = luigi.Parameter(default="user")

    def complete(self) -> bool:
        return False

    def run(self) -> None:
        from pipeline import errors

        cls = {c.kind: c for c in (errors.UserError, errors.InputError, errors.ConfigError,
                                   errors.WeightsError, errors.OutputError)}.get(self.kind, UserError)
        raise cls(self.message)


def check_out_dir(out: Path) -> None:
    """Raise :class:`OutputError` unless ``out`` is (or can become) a writable folder."""
    p = out.expanduser()
    if p.exists() and not p.is_dir():
        raise OutputError(f"--out {out} names an existing file, not a folder; choose another --out")
    anc = p
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise OutputError(f"--out {out}: {anc} is a file, so the folder cannot be created")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise OutputError(f"--out {out}: {anc} is not writable")


def resolve_run(mesh: str, preset: str, overrides: dict, keypoints: str) -> tuple[Config, dict[str, str], str, str]:
    """Check every user input before work starts; returns (config, externals, mesh path, keypoint path).

    Raises:
        UserError: the first problem found, as one line.
    """
    from pipeline.mesh.load import SUPPORTED_EXTENSIONS, mesh_content_hash
    from pipeline.models.encoder import planned_mode

    cfg = load_config(preset, overrides)
    mesh_path = Path(mesh).expanduser().resolve()
    mh = mesh_content_hash(mesh_path)
    if mesh_path.suffix.lower() not in SUPPORTED_EXTENSIONS:
        raise InputError(f"unsupported mesh format '{mesh_path.suffix}' for {mesh_path}; "
                         f"use one of {', '.join(SUPPORTED_EXTENSIONS)}")
    kp_path, kp_hash = "", ""
    if keypoints:
        from pipeline.io.hashing import files_hash
        from pipeline.geometry.frame import Frame
        from pipeline.keypoints.files import load_keypoints

        load_keypoints(keypoints, Frame([0.0, 0.0, 0.0], 1.0), mesh=str(mesh_path))  # validates the file now
        kp_path = str(Path(keypoints).expanduser().resolve())
        kp_hash = files_hash([kp_path])
    if cfg.run.encoder == "clip":  # fail before any work, naming the missing file
        from pipeline.models.clip import require_clip_weights

        for st in (cfg.stage1, cfg.stage2):
            if st.enabled:
                require_clip_weights(st.clip_model, weights_dir=cfg.run.weights_dir or None)
    from pipeline.models.device import planned_device
    from pipeline.stages.keypoints import planned_features

    wd = cfg.run.weights_dir or None
    externals = {"mesh": mh, "keypoints": kp_hash,
                 "encoder_stage1": planned_mode(cfg.run.encoder, cfg.stage1.clip_model, weights_dir=wd),
                 "encoder_stage2": planned_mode(cfg.run.encoder, cfg.stage2.clip_model, weights_dir=wd),
                 "device": planned_device(cfg.run.device),  # a `cuda` run without CUDA fails here, up front
                 "encoder_keypoints": planned_features(cfg)}
    return cfg, externals, str(mesh_path), kp_path


class Abstract(luigi.Task):
    """Mesh -> curves.json, metrics.json, turntable.gif, config.toml in ``--out`` (default ``results/<mesh stem>/``)."""

    mesh = luigi.Parameter(description="OBJ / PLY / OFF / STL / GLB / GLTF; textures of OBJ (MTL map_Kd) and GLB "
                           "are used")
    preset = luigi.Parameter(default="cpu", description=PRESET_HELP)
    out = luigi.Parameter(default="", description="result folder, default results/<mesh stem>/")
    seed = luigi.IntParameter(default=-1, description="seeds every random choice (default: the preset's run.seed)")
    curves = luigi.IntParameter(default=0, description="the abstraction level N: the most strokes the result holds "
                                "(sets run.n_curves; 0 = the preset's, 40 in cpu and paper)")
    encoder = luigi.Parameter(default="", description="auto (CLIP if its weights are on disk, else the line loss, "
                              "recorded), clip, lines, clip-random")
    keypoints = luigi.Parameter(default="", description="JSON list of [x, y, z] in original mesh coordinates (stage "
                                "II localized loss)")
    set = luigi.Parameter(default="", description=SET_HELP)
    up = luigi.Parameter(default="", description=UP_HELP)

    @cached_property
    def resolved(self) -> tuple[Config, dict] | UserError:
        """(config, stage-task parameters) or the user error that stops the run."""
        try:
            overrides = parse_overrides(self.set)
            if self.seed >= 0:
                overrides["run.seed"] = self.seed
            if self.curves:
                overrides["run.n_curves"] = self.curves
            if self.encoder:
                overrides["run.encoder"] = self.encoder
            if self.up:
                overrides["mesh.up"] = self.up
            check_out_dir(self.out_dir())
            cfg, ext, mesh, kp = resolve_run(self.mesh, self.preset, overrides, self.keypoints)
        except UserError as e:
            return e
        params = {"mesh": mesh, "config": cfg.to_json(), "externals": json.dumps(ext, sort_keys=True), "keypoints": kp}
        return cfg, params

    def out_dir(self) -> Path:
        return Path(self.out) if self.out else Path("results") / safe_name(Path(self.mesh).stem)

    def run_key(self) -> str:
        r = self.resolved
        if isinstance(r, UserError):
            return ""
        cfg, p = r
        return keys_for(cfg, json.loads(p["externals"]))[FINAL]

    def requires(self):
        """Every stage the final one needs (the result folder reads several; metrics.json gathers the
        warnings and wall times of all)."""
        r = self.resolved
        if isinstance(r, UserError):
            return InvalidInput(message=str(r), kind=r.kind)
        cfg, p = r
        return {name: TASKS[name](**p) for name in keys_for(cfg, json.loads(p["externals"]))}

    def output(self):
        d = self.out_dir()
        return {n: luigi.LocalTarget(str(d / n)) for n in ("curves.json", "metrics.json", "turntable.gif", "config.toml")}

    def complete(self) -> bool:
        if isinstance(self.resolved, UserError):
            return False
        marker = self.out_dir() / ".wir3d-run.json"
        if not all(t.exists() for t in self.output().values()) or not marker.is_file():
            return False
        try:
            return json.loads(marker.read_text()).get("key") == self.run_key()
        except (OSError, json.JSONDecodeError):
            return False

    def run(self) -> None:
        from pipeline.stages.finalize import finalize

        cfg, p = self.resolved  # type: ignore[misc]
        out = self.out_dir()
        folders = {name: Path(t.path) for name, t in self.input().items()}
        m = finalize(cfg, folders, out, run_started=_STARTED)
        atomic_write_json(out / ".wir3d-run.json", {"key": self.run_key(), "mesh": p["mesh"]})
        from pipeline.report.result_page import write_report

        write_report(out, folders=folders, keypoints=p["keypoints"] or None)
        say(summary_line(out, m, time.perf_counter() - _T0), final=True)


def summary_line(out: Path, m: dict, seconds: float) -> str:
    """``done: <folder>: 40 curves, coverage 0.0053, line P/R 0.71/0.82, 212 s``."""
    parts = [f"{m.get('n_curves', 0)} curves"]
    if m.get("coverage") is not None:
        parts.append(f"coverage {m['coverage']:.4f}")
    if m.get("line_precision") is not None and m.get("line_recall") is not None:
        parts.append(f"line P/R {m['line_precision']:.2f}/{m['line_recall']:.2f}")
    parts.append(f"{seconds:.0f} s")
    return f"done: {out}: " + ", ".join(parts)


__all__ = ["StageTask", "TASKS", "InvalidInput", "Abstract", "resolve_run", "check_out_dir",
           *(cls.__name__ for cls in TASKS.values())]

# Tasks built on Abstract's results: batch runs and comparisons, the applications.
from .batch import Batch, Compare  # noqa: E402,F401
__all__ += ["Batch", "Compare"]
from .apps import Refine, Deform  # noqa: E402,F401
__all__ += ["Refine", "Deform"]
