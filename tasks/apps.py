"""Luigi tasks of the applications: ``Refine`` (keypoint detail refinement) and ``Deform`` (curve handles).

From the repository root::

    luigi --module tasks Refine --run results/spot --keypoints kp.json [--curves-per-keypoint 6]
          [--iterations 100] [--out DIR]            # default DIR: <run>-refine
    luigi --module tasks Deform --run results/spot --edit edit.json [--out DIR] [--tau T] [--top-k K]
                                                    # default DIR: <run>/deform-<edit file stem>

Both read the result folder (``pipeline.apps.result``) and require the run's cached stages they use
(``CleanMesh``, ``RenderTrain``, ``RenderTurntable``: recomputed if the cache was cleared). ``Refine``
caches its optimised curves in ``<cache>/<mesh hash>/refine-<key>/`` (written through a temporary folder,
resumable from the checkpoint beside it), keyed by the run's curves, the keypoints, the config and the
refinement settings, then writes a new result folder (the original stays untouched). A bad input is one
``wir3d: error:`` line and a non-zero exit, as for ``Abstract``.

The CLI flag ``--run`` names a luigi parameter ``run``, which hides ``Task.run``; each task therefore
binds its work method to the instance under that name once luigi has set the parameters.
"""

from __future__ import annotations

import abc
import json
import time
from dataclasses import asdict
from functools import cached_property
from pathlib import Path

import luigi

from pipeline.apps.settings import DeformConfig, RefineConfig, deform_config, refine_config
from pipeline.errors import InputError, UserError, collect_warnings
from pipeline.io.atomic import atomic_dir, atomic_write_json, remove_stale_temporaries
from pipeline.io.cache import safe_name, stage_folder
from pipeline.io.hashing import files_hash, hash_json

from . import TASKS, InvalidInput, _threads, check_out_dir, say
from ._console import StageProgress, stage_console

__all__ = ["Refine", "Deform", "REFINE_VERSION"]

#: code version of the refinement's cached curves; bump when the refinement's results change
REFINE_VERSION = 1


class _ResultTask(luigi.Task):
    """A task reading a result folder given as ``--run``; its work method is :meth:`work`."""

    run = luigi.Parameter(description="a result folder written by Abstract (or Refine)")
    out = luigi.Parameter(default="")

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.run_dir = str(self.__dict__.pop("run"))
        self.run = self.work  # luigi's worker calls task.run()

    @abc.abstractmethod
    def work(self) -> None:
        """Do the task's work (luigi calls it as ``run``, which the ``--run`` parameter hides)."""

    @property
    @abc.abstractmethod
    def resolved(self):
        """The checked inputs, or the UserError that stops the task."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.run_dir})"

    def _stage_requires(self, names: tuple[str, ...]):
        r = self.resolved
        if isinstance(r, UserError):
            return InvalidInput(message=str(r), kind=r.kind)
        params = r["run"].stage_task_params()
        return {n: TASKS[n](**params) for n in names}

    def _marker_ok(self, marker: Path, key: str) -> bool:
        try:
            return json.loads(marker.read_text()).get("key") == key
        except (OSError, json.JSONDecodeError):
            return False


class Refine(_ResultTask):
    """Keypoint detail refinement: new curves around ``--keypoints`` (original mesh coordinates), the run's
    curves frozen; writes a new result folder (default ``<run>-refine``)."""

    out = luigi.Parameter(default="", description="the refined result's folder (default <run>-refine)")
    keypoints = luigi.Parameter(description="JSON list of [x, y, z] in the mesh's original coordinates")
    curves_per_keypoint = luigi.OptionalIntParameter(
        default=None, description=f"new curves started around each keypoint (default: the config's refine section or "
        f"{RefineConfig.curves_per_keypoint})")
    iterations = luigi.OptionalIntParameter(default=None, description=f"optimisation steps of the new curves "
                                            f"(default: {RefineConfig.iterations})")

    @cached_property
    def resolved(self) -> dict | UserError:
        from pipeline.apps.result import open_result
        from pipeline.keypoints.files import load_keypoints

        try:
            run = open_result(self.run_dir)
            kp = load_keypoints(self.keypoints, run.frame)
            if len(kp) == 0:
                raise InputError(f"keypoint file {self.keypoints} holds no keypoints")
            settings = refine_config(run.cfg, curves_per_keypoint=self.curves_per_keypoint,
                                     iterations=self.iterations)
            out = Path(self.out) if self.out else Path(f"{str(run.folder).rstrip('/')}-refine")
            check_out_dir(out)
            if out.resolve() == run.folder.resolve():
                raise InputError(f"--out {out} is the run's own folder; the refined result goes to a new folder")
            kp_path = str(Path(self.keypoints).expanduser().resolve())
            key = hash_json({"v": REFINE_VERSION, "curves": files_hash([run.folder / "curves.json"]),
                             "keypoints": files_hash([kp_path]), "config": run.cfg.to_dict(),
                             "encoder": run.encoder(2), "settings": asdict(settings)})
        except UserError as e:
            return e
        return {"run": run, "kp": kp, "kp_path": kp_path, "settings": settings, "out": out, "key": key}

    def requires(self):
        return self._stage_requires(("clean", "render_train", "render_turntable"))

    def output(self):
        r = self.resolved
        d = r["out"] if isinstance(r, dict) else Path(self.out or "refine-invalid")
        return {n: luigi.LocalTarget(str(d / n)) for n in ("curves.json", "metrics.json", "turntable.gif", "config.toml")}

    def complete(self) -> bool:
        r = self.resolved
        if isinstance(r, UserError) or not all(t.exists() for t in self.output().values()):
            return False
        return self._marker_ok(r["out"] / ".wir3d-run.json", r["key"])

    def work(self) -> None:
        import torch

        from pipeline.apps.outputs import write_refine_result

        r = self.resolved
        run = r["run"]
        folders = {n: Path(t.path) for n, t in self.input().items()}
        cache = stage_folder(run.mesh_hash, "refine", r["key"])
        remove_stale_temporaries(cache.parent)
        t0 = time.perf_counter()
        torch.set_num_threads(_threads(run.cfg))
        say(f"refine ({run.folder.name}, {len(r['kp'])} keypoints)")
        with collect_warnings() as log:
            if not (cache / "curves.json").is_file():
                self._bar = StageProgress(f"refine ({run.folder.name})")
                with stage_console():
                    try:
                        self._optimise(cache, run, r, folders)
                    finally:
                        self._bar.close()
            cached = json.loads((cache / "curves.json").read_text())
            info = json.loads((cache / "refine.json").read_text())
            new = torch.tensor(cached["curves"], dtype=torch.float32).reshape(-1, 4, 3)
            kp_doc = {"file": r["kp_path"], "points": run.frame.to_original(r["kp"]).tolist(),
                      "normalized": r["kp"].double().tolist()}
            warnings = list(dict.fromkeys(list(info.get("warnings", [])) + log.messages))
            m = write_refine_result(r["out"], run, new, cached["keypoint"], kp_doc, info, folders, warnings)
        atomic_write_json(r["out"] / ".wir3d-run.json", {"key": r["key"], "mesh": run.mesh,
                                                         "refine_of": str(run.folder.resolve())})
        say(f"done: {r['out']}: {m['n_curves']} curves ({m['n_curves_refine']} new around "
            f"{m['keypoints']} keypoints, {info['n_views']} views), {time.perf_counter() - t0:.0f} s", final=True)

    def _optimise(self, cache: Path, run, r: dict, folders: dict[str, Path]) -> None:
        from pipeline.apps.refine import refine_curves
        from pipeline.render.targets import load_render_set
        from pipeline.stages.clean import load_clean_mesh

        V, F, _ = load_clean_mesh(folders["clean"])
        renders = load_render_set(folders["render_train"])
        ckpt = cache.parent / f"{cache.name}.ckpt"
        t0 = time.perf_counter()
        with atomic_dir(cache) as tmp, collect_warnings() as log:
            res = refine_curves(run.curves, r["kp"], renders, V, F, run.cfg, run.encoder(2), r["settings"],
                                checkpoint=ckpt, signature=r["key"], progress=self._progress)
            atomic_write_json(tmp / "curves.json", {"curves": res.curves.double().tolist(),
                                                    "keypoint": [int(k) for k in res.owner]})
            info = dict(res.info, seconds=round(time.perf_counter() - t0, 3), warnings=log.messages)
            atomic_write_json(tmp / "refine.json", info)
        ckpt.unlink(missing_ok=True)

    def _progress(self, done: int, total: int, parts: dict) -> None:
        if "total" in parts:
            self._bar(done, total, parts)
        try:
            self.set_progress_percentage(int(100 * done / max(total, 1)))
        except Exception:  # cosmetic
            pass


class Deform(_ResultTask):
    """Curve-handle deformation of the run's cleaned mesh by ``--edit`` (a JSON list of control-point moves
    or 4x4 curve transforms, original coordinates); writes the deformed OBJ (UVs and texture kept)."""

    out = luigi.Parameter(default="", description="folder of the deformed mesh (default <run>/deform-<edit file stem>)")
    edit = luigi.Parameter(description="edit file: JSON list of {curve, control_point, position} or {curve, matrix}")
    tau = luigi.OptionalFloatParameter(default=None, description=f"skinning temperature: w = softmax(-|v - p|² / tau) "
                                       f"(default: the config's deform section or {DeformConfig.tau})")
    top_k = luigi.OptionalIntParameter(default=None, description=f"curve points each vertex is skinned to "
                                       f"(default: {DeformConfig.top_k})")

    @cached_property
    def resolved(self) -> dict | UserError:
        from pipeline.apps.edits import load_edits
        from pipeline.apps.result import open_result

        try:
            run = open_result(self.run_dir)
            edits = load_edits(self.edit, len(run.curves))
            settings = deform_config(run.cfg, tau=self.tau, top_k=self.top_k)
            out = Path(self.out) if self.out else run.folder / f"deform-{safe_name(Path(self.edit).stem)}"
            check_out_dir(out)
            key = hash_json({"curves": files_hash([run.folder / "curves.json"]), "edit": files_hash([self.edit]),
                             "settings": asdict(settings), "mesh": run.mesh_hash})
        except UserError as e:
            return e
        return {"run": run, "edits": edits, "settings": settings, "out": out, "key": key}

    def requires(self):
        return self._stage_requires(("clean",))

    def output(self):
        r = self.resolved
        d = r["out"] if isinstance(r, dict) else Path(self.out or "deform-invalid")
        return luigi.LocalTarget(str(d / "deformed.obj"))

    def complete(self) -> bool:
        r = self.resolved
        if isinstance(r, UserError) or not self.output().exists():
            return False
        return self._marker_ok(r["out"] / "deform.json", r["key"])

    def work(self) -> None:
        from pipeline.apps.outputs import deform_result

        r = self.resolved
        run = r["run"]
        say(f"deform ({run.folder.name}, {len(r['edits'])} edit{'s' if len(r['edits']) != 1 else ''})")
        s = deform_result(r["out"], run, Path(self.input()["clean"].path), r["edits"], r["settings"], Path(self.edit))
        s["key"] = r["key"]
        atomic_write_json(r["out"] / "deform.json", s)
        say(f"done: {r['out'] / s['mesh']}: {s['moved_vertices']} of {s['vertices']} vertices moved "
            f"(at most {s['max_displacement']:.4g}), weights {s['seconds']['weights']:.2f} s", final=True)
