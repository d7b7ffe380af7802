"""Thin luigi tasks: parameters, ``requires()``, ``output()``, ``run()`` calling ``pipeline.stages``.

Main entry point (from the repo root; ``luigi.cfg`` selects the local scheduler and non-zero exit codes)::

    luigi --module tasks Abstract --mesh ../shared/meshes/spot/spot.obj [--preset cpu] [--out DIR] [--seed N]
          [--encoder auto|clip|lines|clip-random] [--keypoints FILE] [--set "stage1.iterations=400 ..."]

Every stage writes one folder ``<cache>/<mesh hash>/<stage>-<key>/`` through a temporary folder that is
renamed when complete, so a killed run never leaves an output that looks finished, and a rerun resumes
at the first missing stage (optimisation stages also resume from their checkpoint).
"""

from __future__ import annotations

import json
import os
from functools import cached_property
from pathlib import Path

import luigi

from pipeline import stages as S
from pipeline.cache import atomic_dir, atomic_write_json, cache_root, mesh_content_hash, safe_name
from pipeline.config import Config, load_config, parse_overrides
from pipeline.errors import UserError

from ._logging import setup_logging

setup_logging()

__all__ = ["CleanMesh", "RenderViews", "StageI", "StageII", "Evaluate", "Abstract", "InvalidInput"]


def _cores_per_worker() -> int:
    workers = max(1, luigi.configuration.get_config().getint("core", "workers", 1))
    return max(1, (os.cpu_count() or 1) // workers)


def _threads(cfg: Config) -> int:
    """Torch threads: ``run.threads`` or, when 0, the cores divided by the luigi workers."""
    return cfg.run.threads if cfg.run.threads > 0 else _cores_per_worker()


class _StageTask(luigi.Task):
    """Common parameters of the internal stages. ``config`` is the resolved config as JSON."""

    mesh = luigi.Parameter()
    mesh_hash = luigi.Parameter()
    config = luigi.Parameter()
    keypoints = luigi.Parameter(default="")
    keypoints_hash = luigi.Parameter(default="")

    stage_name = ""

    @cached_property
    def cfg(self) -> Config:
        return Config.from_json(self.config)

    @cached_property
    def keys(self) -> dict[str, str]:
        return S.stage_keys(self.cfg, self.mesh_hash, self.keypoints_hash)

    def folder(self, name: str | None = None) -> Path:
        name = name or self.stage_name
        return cache_root() / self.mesh_hash / f"{name}-{self.keys[name]}"

    def output(self):
        return luigi.LocalTarget(str(self.folder()))

    def __repr__(self) -> str:  # the config JSON is long; the cache key identifies it
        return f"{type(self).__name__}({Path(self.mesh).name}, {self.folder().name})"

    def _common(self) -> dict:
        return {"mesh": self.mesh, "mesh_hash": self.mesh_hash, "config": self.config,
                "keypoints": self.keypoints, "keypoints_hash": self.keypoints_hash}

    def _status(self, msg: str) -> None:
        try:
            self.set_status_message(msg)
        except Exception:  # status is cosmetic; never fail a stage because of it
            pass


class InvalidInput(luigi.Task):
    """Stands in for the pipeline when the input cannot be used; fails with one clear line."""

    message = luigi.Parameter()

    def complete(self) -> bool:
        return False

    def run(self) -> None:
        raise UserError(self.message)


class CleanMesh(_StageTask):
    stage_name = "clean"

    def run(self) -> None:
        with atomic_dir(self.folder()) as tmp:
            S.clean(self.mesh, self.cfg, tmp, log=self._status)


class RenderViews(_StageTask):
    """Blender renders for one view set: ``train`` (Freestyle, surface, depth), ``novel`` (the 24
    evaluation views), ``turntable``."""

    view_set = luigi.ChoiceParameter(choices=["train", "novel", "turntable"], default="train")

    @property
    def stage_name(self) -> str:  # type: ignore[override]
        return f"render_{self.view_set}"

    def requires(self):
        return CleanMesh(**self._common())

    def run(self) -> None:
        cfg = self.cfg
        cams, kinds = {
            "train": (S.training_cameras(cfg), ("freestyle", "surface", "depth")),
            "novel": (S.novel_cameras(cfg), ("freestyle", "surface")),  # surface: LPIPS / CLIP^img
            "turntable": (S.turntable_cameras(cfg), ("surface",)),
        }[self.view_set]
        with atomic_dir(self.folder()) as tmp:
            S.render(Path(self.input().path), cams, cfg, tmp, kinds, threads=_cores_per_worker(),
                     progress=lambda i, n: self.set_progress_percentage(int(100 * i / max(n, 1))))


class _Optimise(_StageTask):
    stage = 1

    def _progress(self, it: int, total: int, parts: dict) -> None:
        self._status(f"iteration {it}/{total} loss {parts.get('total', float('nan')):.4f}")
        self.set_progress_percentage(int(100 * it / max(total, 1)))

    def run(self) -> None:
        import torch

        torch.set_num_threads(_threads(self.cfg))
        clean_dir = Path(self.input()["clean"].path)
        render_dir = Path(self.input()["render"].path)
        prev = Path(self.input()["prev"].path) if "prev" in self.input() else None
        final = self.folder()
        ckpt = final.parent / f"{final.name}.ckpt"
        with atomic_dir(final) as tmp:
            S.optimize(self.stage, self.cfg, clean_dir, render_dir, tmp, prev_dir=prev,
                       keypoints=self.keypoints if self.stage == 2 else None,
                       checkpoint=ckpt, signature=self.keys[self.stage_name], log=self._status,
                       progress=self._progress)
        ckpt.unlink(missing_ok=True)


class StageI(_Optimise):
    stage_name = "stage1"
    stage = 1

    def requires(self):
        c = self._common()
        return {"clean": CleanMesh(**c), "render": RenderViews(view_set="train", **c)}


class StageII(_Optimise):
    stage_name = "stage2"
    stage = 2

    def requires(self):
        c = self._common()
        return {"clean": CleanMesh(**c), "render": RenderViews(view_set="train", **c), "prev": StageI(**c)}


class Evaluate(_StageTask):
    stage_name = "eval"

    def requires(self):
        c = self._common()
        req = {"clean": CleanMesh(**c), "final": StageII(**c), "turntable": RenderViews(view_set="turntable", **c)}
        if self.cfg.eval.novel_views:
            req["novel"] = RenderViews(view_set="novel", **c)
        return req

    def run(self) -> None:
        import torch

        torch.set_num_threads(_threads(self.cfg))
        i = self.input()
        with atomic_dir(self.folder()) as tmp:
            S.evaluate(self.cfg, Path(i["clean"].path), Path(i["final"].path),
                       Path(i["novel"].path) if "novel" in i else None, Path(i["turntable"].path), tmp)


class Abstract(luigi.Task):
    """Mesh -> curves.json, metrics.json, turntable.gif, config.toml in ``--out``
    (default ``results/<mesh stem>/``)."""

    mesh = luigi.Parameter()
    preset = luigi.Parameter(default="cpu")
    out = luigi.Parameter(default="")
    seed = luigi.IntParameter(default=-1)
    encoder = luigi.Parameter(default="")
    keypoints = luigi.Parameter(default="")
    set = luigi.Parameter(default="", description="config overrides, e.g. 'stage1.iterations=400 run.threads=2'")

    @cached_property
    def resolved(self) -> tuple[Config, dict] | str:
        """(config, stage-task parameters) or the one-line message of what is wrong."""
        try:
            overrides = parse_overrides(self.set)
            if self.seed >= 0:
                overrides["run.seed"] = self.seed
            if self.encoder:
                overrides["run.encoder"] = self.encoder
            cfg = load_config(self.preset, overrides)
            mesh = str(Path(self.mesh).expanduser().resolve())
            mh = mesh_content_hash(mesh)
            kp_hash = ""
            if self.keypoints:
                from pipeline.semantic import load_keypoints

                load_keypoints(self.keypoints, [0.0, 0.0, 0.0], 1.0)  # validates the file now
                kp_hash = mesh_content_hash(self.keypoints)
                kp = str(Path(self.keypoints).resolve())
            else:
                kp = ""
            if cfg.run.encoder == "clip":  # fail before any work, naming the missing file
                from pipeline.encoders import require_clip_weights

                for st in (cfg.stage1, cfg.stage2):
                    if st.enabled:
                        require_clip_weights(st.clip_model, weights_dir=cfg.run.weights_dir or None)
        except UserError as e:
            return str(e)
        params = {"mesh": mesh, "mesh_hash": mh, "config": cfg.to_json(), "keypoints": kp, "keypoints_hash": kp_hash}
        return cfg, params

    def out_dir(self) -> Path:
        return Path(self.out) if self.out else Path("results") / safe_name(Path(self.mesh).stem)

    def run_key(self) -> str:
        r = self.resolved
        if isinstance(r, str):
            return ""
        cfg, p = r
        return S.stage_keys(cfg, p["mesh_hash"], p["keypoints_hash"])["eval"]

    def requires(self):
        r = self.resolved
        if isinstance(r, str):
            return InvalidInput(message=r)
        cfg, p = r
        return {"eval": Evaluate(**p), "final": StageII(**p), "clean": CleanMesh(**p),
                "train": RenderViews(view_set="train", **p), "stage1": StageI(**p)}

    def output(self):
        d = self.out_dir()
        return {n: luigi.LocalTarget(str(d / n)) for n in ("curves.json", "metrics.json", "turntable.gif", "config.toml")}

    def complete(self) -> bool:
        if isinstance(self.resolved, str):
            return False
        marker = self.out_dir() / ".wir3d-run.json"
        if not all(t.exists() for t in self.output().values()) or not marker.is_file():
            return False
        try:
            return json.loads(marker.read_text()).get("key") == self.run_key()
        except (OSError, json.JSONDecodeError):
            return False

    def run(self) -> None:
        cfg, p = self.resolved  # type: ignore[misc]
        i = self.input()
        out = self.out_dir()
        out.mkdir(parents=True, exist_ok=True)
        S.finalize(cfg, Path(i["clean"].path), Path(i["stage1"].path), Path(i["final"].path),
                   Path(i["eval"].path), Path(i["train"].path), out)
        atomic_write_json(out / ".wir3d-run.json", {"key": self.run_key(), "mesh": p["mesh"]})
