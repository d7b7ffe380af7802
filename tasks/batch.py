"""``Batch``: every mesh of a dataset folder through ``Abstract``; ``Compare``: two batch outputs side by side.

::

    luigi --module tasks Batch --dataset DIR [--preset cpu] [--out DIR] [--set "k=v ..."] [--up AXIS] [--workers N]
          [--scheduler-host H --scheduler-port P]   # with a central luigid (see README "Datasets and batch runs")
    luigi --module tasks Compare --batch-a DIR --batch-b DIR [--out FILE.md]

``Batch`` requires one ``Abstract`` per mesh file under ``--dataset`` (any format of
``pipeline.mesh.load.SUPPORTED_EXTENSIONS``, sub-folders included, hidden ones not), writing each result into
``<out>/<mesh name>/``. A file that is not a usable input is *rejected* before any work (the check
``Abstract`` itself makes, ``tasks.resolve_run``) and is a row of the summary, not a failure. One mesh failing
does not stop the others (luigi runs every branch whose requirements are done); rerunning the same command
redoes only what failed or is missing, by luigi's completeness of every stage folder and result folder.

The summary (``summary.csv``, ``summary.md``, ``summary.json``), each mesh's ``report.html`` and the batch's
``index.html`` are written by ``Batch.run`` when every mesh is done, and also after every mesh that
finishes or fails (luigi event handlers in the worker process), so a batch with failures still leaves an
up-to-date summary. Each row's status is read from the folders: ``ok`` (its result folder is complete),
``rejected`` (the input error, one line), ``failed`` (the error of the stage that failed, recorded by the
failure handler), ``pending`` (not finished: running on another worker, or the batch was stopped).

Peak memory: while a stage of a batch mesh runs, a thread samples the resident set of the worker process
and its children (Blender) every 0.2 s with psutil when it is installed (else the getrusage high-water mark
of the process and its children, an upper bound); each stage's record lives in ``<out>/.batch/<mesh>/``.
"""

from __future__ import annotations

import fcntl
import json
import os
import shlex
import socket
import threading
import time
from contextlib import contextmanager
from functools import cached_property
from pathlib import Path
from typing import Iterator

import luigi

from pipeline.config import load_config, parse_overrides
from pipeline.errors import InputError, UserError
from pipeline.io.atomic import atomic_write_json
from pipeline.io.cache import safe_name
from pipeline.stages import keys_for

from . import PRESET_HELP, UP_HELP, Abstract, StageTask, say

__all__ = ["Batch", "Compare", "dataset_meshes", "mesh_names"]

_STATE = ".batch"  # per-mesh stage records and the lock, inside the batch folder


def dataset_meshes(dataset: Path) -> list[Path]:
    """Every supported mesh file under ``dataset`` (recursively, following links to folders, each real folder
    once; hidden files and folders skipped), sorted.

    Raises:
        InputError: ``dataset`` is not a folder, or holds no mesh file.
    """
    from pipeline.mesh.load import SUPPORTED_EXTENSIONS

    root = Path(dataset).expanduser()
    if not root.is_dir():
        raise InputError(f"--dataset {dataset} is not a folder")
    files, seen = [], set()
    for here, dirs, names in os.walk(root, followlinks=True):
        real = os.path.realpath(here)
        if real in seen:  # a link cycle, or the same folder linked twice
            dirs[:] = []
            continue
        seen.add(real)
        dirs[:] = sorted(d for d in dirs if not d.startswith("."))
        files += [Path(here) / n for n in names if not n.startswith(".")
                  and Path(n).suffix.lower() in SUPPORTED_EXTENSIONS and (Path(here) / n).is_file()]
    files.sort()
    if not files:
        raise InputError(f"--dataset {dataset} holds no mesh file ({', '.join(SUPPORTED_EXTENSIONS)})")
    return files


def mesh_names(files: list[Path], root: Path) -> list[str]:
    """A result-folder name per file: its stem, or where stems collide its path under ``root`` with the
    extension (``chair/model.obj`` and ``desk/model.obj`` -> ``chair_model_obj``, ``desk_model_obj``)."""
    stems = [f.stem for f in files]
    return [safe_name(s if stems.count(s) == 1 else "_".join(f.relative_to(root).with_suffix("").parts)
                      + "_" + f.suffix.lstrip(".").lower()) for f, s in zip(files, stems)]


def _follow_cli_workers() -> None:
    """``tasks._threads`` reads ``[core] workers`` from the config files, while ``--workers N`` given on the
    command line lives in luigi's ``core()`` only; copy it into the config so torch threads follow
    cores / workers in batch runs too."""
    cfg = luigi.configuration.get_config()
    n = luigi.interface.core().workers
    if not cfg.has_section("core"):
        cfg.add_section("core")
    cfg.set("core", "workers", str(n))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return pid > 0
    return pid > 0


def _json(p: Path) -> dict:
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return {}


@contextmanager
def _locked(path: Path) -> Iterator[None]:
    """An exclusive lock file: one writer of the summary at a time, across worker processes (and
    machines, on a file system with working locks)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


class Batch(luigi.Task):
    """Every mesh under ``--dataset`` through ``Abstract`` with one preset; summary, reports and index in ``--out``
    (default ``results/batch-<dataset>-<preset>/``)."""

    dataset = luigi.Parameter(description="folder of mesh files (searched recursively)")
    preset = luigi.Parameter(default="cpu", description=PRESET_HELP)
    out = luigi.Parameter(default="", description="batch folder (default results/batch-<dataset>-<preset>)")
    set = luigi.Parameter(default="", description="config overrides for every mesh, e.g. 'stage1.iterations=400'")
    up = luigi.Parameter(default="", description=UP_HELP)

    def out_dir(self) -> Path:
        if self.out:
            return Path(self.out)
        name = Path(self.dataset).expanduser().resolve().name
        return Path("results") / f"batch-{safe_name(name)}-{safe_name(self.preset)}"

    @cached_property
    def items(self) -> list[tuple[str, Path, Abstract]]:
        """(name, mesh file, its Abstract task) per mesh of the dataset.

        Raises:
            UserError: the dataset is not a folder of meshes, or the preset / --set cannot be used (a
                problem of the whole batch, not of one mesh).
        """
        load_config(self.preset, {**parse_overrides(self.set), **({"mesh.up": self.up} if self.up else {})})
        files = dataset_meshes(Path(self.dataset))
        root = Path(self.dataset).expanduser()
        return [(n, f, Abstract(mesh=str(f), preset=self.preset, out=str(self.out_dir() / n), set=self.set,
                                up=self.up))
                for n, f in zip(mesh_names(files, root), files)]

    @cached_property
    def _verdicts(self) -> dict[str, str]:
        return _json(self.out_dir() / _STATE / "inputs.json")

    def input_problem(self, task: Abstract) -> str:
        """Why the mesh of ``task`` cannot be used ("" if it can): the check ``Abstract`` makes before any
        work, then the mesh reader's validation (what CleanMesh would raise), remembered per content hash and
        path in ``<out>/.batch/inputs.json`` so a rerun does not read every mesh again."""
        from pipeline.mesh.load import load_mesh

        r = task.resolved
        if isinstance(r, UserError):
            return str(r)
        _, p = r
        h = f'{json.loads(p["externals"])["mesh"]} {p["mesh"]}'  # the reason names the file
        if h not in self._verdicts:
            try:
                load_mesh(p["mesh"])
                self._verdicts[h] = ""
            except UserError as e:
                self._verdicts[h] = str(e)
            atomic_write_json(self.out_dir() / _STATE / "inputs.json", self._verdicts)
        return self._verdicts[h]

    def accepted(self) -> list[tuple[str, Path, Abstract]]:
        return [it for it in self.items if not self.input_problem(it[2])]

    def requires(self):
        _follow_cli_workers()
        try:
            accepted = self.accepted()
        except UserError:
            return []  # run() raises it: luigi prints a failed run as the one line "wir3d: error: ..."
        for name, _, task in accepted:
            _watch(self, name, task)
        return [task for _, _, task in accepted]

    def output(self):
        d = self.out_dir()
        return {n: luigi.LocalTarget(str(d / n)) for n in ("summary.csv", "summary.md", "summary.json", "index.html")}

    def complete(self) -> bool:
        try:
            self.items
        except UserError:
            return False
        if not all(t.complete() for t in self.requires()):
            return False
        if not all(t.exists() for t in self.output().values()):
            return False
        d = self.out_dir()
        if {r.get("mesh") for r in _json(d / "summary.json").get("rows", [])} != {n for n, _, _ in self.items}:
            return False  # a mesh was added to or removed from the dataset
        newest = max(((d / n / ".wir3d-run.json").stat().st_mtime for n, _, _ in self.accepted()
                      if (d / n / ".wir3d-run.json").is_file()), default=0.0)
        return (d / "summary.json").stat().st_mtime >= newest and all(
            (d / n / "report.html").is_file() for n, _, _ in self.accepted())

    def run(self) -> None:
        write_outputs(self, final=True)

    # -- the rows --------------------------------------------------------------------------------
    def meta(self) -> dict:
        cmd = f"luigi --module tasks Batch --dataset {shlex.quote(str(self.dataset))} --preset {self.preset}"
        if self.out:
            cmd += f" --out {shlex.quote(str(self.out))}"
        if self.set:
            cmd += f" --set {shlex.quote(self.set)}"
        if self.up:
            cmd += f" --up={shlex.quote(self.up)}"
        return {"dataset": Path(self.dataset).expanduser().resolve().name, "dataset_path": str(self.dataset),
                "preset": self.preset, "set": self.set, "command": cmd,
                "written": time.strftime("%Y-%m-%d %H:%M:%S"), "host": socket.gethostname()}

    def status(self, name: str, task: Abstract) -> tuple[str, str, float | None]:
        """(status, reason, peak memory MB) of one mesh, from its folders and its stage records."""
        problem = self.input_problem(task)
        if problem:
            return "rejected", problem, None
        cfg, p = task.resolved  # type: ignore[misc]
        current = {f"{s}-{k}" for s, k in keys_for(cfg, json.loads(p["externals"])).items()} | {"finalize"}
        recs = [rec for rec in (_json(f) for f in sorted((self.out_dir() / _STATE / name).glob("*.json")))
                if rec.get("folder") in current]
        peaks = [rec["peak_rss_mb"] for rec in recs if rec.get("status") == "ok" and rec.get("peak_rss_mb")]
        peak = max(peaks) if peaks else None
        if task.complete():
            return "ok", "", peak
        recs.sort(key=lambda rec: rec.get("time", 0), reverse=True)
        for want in ("rejected", "failed"):
            bad = [rec for rec in recs if rec.get("status") == want]
            if bad:
                return want, f"{bad[0]['stage']}: {bad[0].get('error', '')}", peak
        running = [rec for rec in recs if rec.get("status") == "running"]
        if running:
            rec = running[0]
            if rec.get("host") == socket.gethostname() and not _pid_alive(int(rec.get("pid", 0))):
                return "pending", f"{rec['stage']} was stopped before it finished (its process is gone)", peak
            return "pending", f"{rec['stage']} started on {rec.get('host')} (pid {rec.get('pid')})", peak
        return "pending", "not run yet, or stopped before it finished", peak

    def rows(self) -> list[dict]:
        from pipeline.report import result_row

        out = []
        for name, f, task in self.items:
            status, reason, peak = self.status(name, task)
            out.append(result_row(name, str(f), self.out_dir() / name, status, reason, peak))
        return out


def write_outputs(batch: Batch, only_report: str | None = None, final: bool = False) -> dict:
    """Summary files, the missing or stale ``report.html`` of the finished meshes, and ``index.html``; ``final``:
    the batch's last line (printed under ``--quiet`` too)."""
    from pipeline.report import write_index, write_report, write_summary

    out = batch.out_dir()
    with _locked(out / _STATE / "lock"):
        rows = batch.rows()
        for r in rows:
            d = out / r["result"]
            rep = d / "report.html"
            stale = not rep.is_file() or rep.stat().st_mtime < (d / "metrics.json").stat().st_mtime
            if r["status"] == "ok" and (stale or r["mesh"] == only_report):
                write_report(d, title=r["mesh"])
        agg = write_summary(out, rows, batch.meta())
        write_index(out)
    c = agg["counts"]
    say(f"batch {out}: {c['ok']} ok, {c['rejected']} rejected, {c['failed']} failed, {c['pending']} pending "
        f"(summary.md, index.html)", final=final)
    return agg


# -- event handlers: stage records, peak memory, summary refresh -----------------------------------

_STAGE_OWNERS: dict[tuple[str, str], list[tuple[Batch, str]]] = {}  # (mesh, config json) -> batches
_ABSTRACT_OWNERS: dict[str, list[tuple[Batch, str]]] = {}  # Abstract.out -> batches
_SAMPLERS: dict[int, "_PeakMemory"] = {}


def _watch(batch: Batch, name: str, task: Abstract) -> None:
    _, p = task.resolved  # type: ignore[misc]
    for reg, key in ((_STAGE_OWNERS, (p["mesh"], p["config"])), (_ABSTRACT_OWNERS, task.out)):
        owners = reg.setdefault(key, [])
        if not any(b is batch for b, _ in owners):
            owners.append((batch, name))


def _owners(task) -> tuple[list[tuple[Batch, str]], str, str]:
    """(batches, stage name, stage folder name) of a task that belongs to a watched batch mesh."""
    if isinstance(task, StageTask):
        owners = _STAGE_OWNERS.get((task.mesh, task.config), [])
        return (owners, task.stage_name, task.folder().name) if owners else ([], "", "")
    if isinstance(task, Abstract):
        return _ABSTRACT_OWNERS.get(task.out, []), "finalize", "finalize"
    return [], "", ""


class _PeakMemory:
    """Largest resident set of this process plus its children while a task runs (MB)."""

    def __init__(self, every: float = 0.2) -> None:
        self.peak = 0.0
        self._stop = threading.Event()
        try:
            import psutil

            self._proc = psutil.Process()
        except ImportError:
            self._proc = None
        self._sample()
        self._thread = threading.Thread(target=self._loop, args=(every,), daemon=True)
        self._thread.start()

    def _sample(self) -> None:
        if self._proc is None:
            import resource

            kb = max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
                     resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
            self.peak = max(self.peak, kb / 1024.0)
            return
        total = 0
        try:
            procs = [self._proc, *self._proc.children(recursive=True)]
        except Exception:
            procs = [self._proc]
        for p in procs:
            try:
                total += p.memory_info().rss
            except Exception:  # a child that just exited
                pass
        self.peak = max(self.peak, total / 2**20)

    def _loop(self, every: float) -> None:
        while not self._stop.wait(every):
            self._sample()

    def stop(self) -> float:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._sample()
        return round(self.peak, 1)


def _record(batch: Batch, name: str, stage: str, folder: str, **fields) -> None:
    atomic_write_json(batch.out_dir() / _STATE / name / f"{stage}.json",
                      {"stage": stage, "folder": folder, "host": socket.gethostname(), "pid": os.getpid(),
                       "time": time.time(), **fields})


def _on_start(task) -> None:
    owners, stage, folder = _owners(task)
    if not owners:
        return
    _SAMPLERS[id(task)] = _PeakMemory()
    for batch, name in owners:
        _record(batch, name, stage, folder, status="running")


def _finish(task, status: str, error: str = "") -> None:
    owners, stage, folder = _owners(task)
    if not owners:
        return
    sampler = _SAMPLERS.pop(id(task), None)
    peak = sampler.stop() if sampler is not None else None
    for batch, name in owners:
        _record(batch, name, stage, folder, status=status, error=error, peak_rss_mb=peak)
        if status != "ok" or isinstance(task, Abstract):
            write_outputs(batch, only_report=name if isinstance(task, Abstract) else None)


def _on_success(task) -> None:
    _finish(task, "ok")


def _on_failure(task, exc) -> None:
    if isinstance(exc, UserError):
        _finish(task, "rejected", str(exc))
    else:
        msg = " ".join(str(exc).split())
        _finish(task, "failed", f"{type(exc).__name__}: {msg}"[:400])


def _on_process_failure(task, message) -> None:
    """A worker's task process died (killed, out of memory) or ran past its timeout."""
    _finish(task, "failed", " ".join(str(message).split())[:400])


for _cls in (StageTask, Abstract):
    _cls.event_handler(luigi.Event.START)(_on_start)
    _cls.event_handler(luigi.Event.SUCCESS)(_on_success)
    _cls.event_handler(luigi.Event.FAILURE)(_on_failure)
    _cls.event_handler(luigi.Event.PROCESS_FAILURE)(_on_process_failure)
    _cls.event_handler(luigi.Event.TIMEOUT)(_on_process_failure)


class Compare(luigi.Task):
    """``compare.md`` of two batch folders (per mesh and metric: both values and the winner; win counts and
    mean ratios). ``--out``: a ``.md`` file or a folder (default ``results/compare-<A>-<B>/compare.md``)."""

    batch_a = luigi.Parameter(description="batch folder A")
    batch_b = luigi.Parameter(description="batch folder B")
    out = luigi.Parameter(default="")

    def _path(self) -> Path:
        a, b = Path(self.batch_a), Path(self.batch_b)
        o = Path(self.out) if self.out else Path("results") / f"compare-{a.name}-{b.name}"
        return o if o.suffix == ".md" else o / "compare.md"

    def output(self):
        return luigi.LocalTarget(str(self._path()))

    def complete(self) -> bool:
        p = self._path()
        srcs = [Path(x) / "summary.json" for x in (self.batch_a, self.batch_b)]
        return p.is_file() and all(s.is_file() and s.stat().st_mtime <= p.stat().st_mtime for s in srcs)

    def run(self) -> None:
        from pipeline.report import write_compare

        say(f"compare: wrote {write_compare(Path(self.batch_a), Path(self.batch_b), self._path())}", final=True)
