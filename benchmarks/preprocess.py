"""Wall seconds and peak memory of every preprocessing stage and of stage I, per mesh, from an empty cache.

Run from the repository root::

    .venv/bin/python -m benchmarks.preprocess                       # nefertiti and spot, preset cpu
    .venv/bin/python -m benchmarks.preprocess --meshes spot --preset smoke --out /tmp/pre.json

Each stage the result needs before optimising (``clean``, ``render_train``, ``render_novel``,
``render_turntable`` and ``evidence`` where the preset uses it), then ``stage1``, runs alone in a fresh child
process (``--one STAGE``: ``luigi.build`` of that stage's task, its inputs already done) against a temporary
cache, so nothing is cached from earlier runs and each stage's memory is its own. Per stage:

* ``seconds``: the stage's own wall time (``stage_info.json``, what ``metrics.json`` reports);
* ``process_seconds``: wall time of the child process (adds Python start-up and imports, ~2-4 s);
* ``peak_rss_mb``: the largest sum of resident sets of the child and its children (the Blender worker)
  sampled every 0.1 s (psutil); ``max_rss_mb``: the kernel's high-water mark of the largest single process
  of that tree (``wait4``).

The goal for nefertiti on 2 cores (issue 9): every preprocessing stage together <= 120 s (the authors'
README: 1-3 h on a GPU machine). Prints a table; writes ``benchmarks/results/preprocess.json`` (preset
cpu) or ``preprocess-<preset>.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if __package__ in (None, ""):  # run as a script: make the repository root importable
    sys.path.insert(0, str(REPO))

SHARED = (REPO / ".." / "shared" / "meshes").resolve()
PRE = ("clean", "render_train", "render_novel", "render_turntable", "evidence")
GOAL_SECONDS = 120.0


def mesh_path(name: str) -> Path:
    p = Path(name)
    return p if p.suffix else SHARED / name / f"{name}.obj"


def _task(mesh: str, preset: str, overrides: str):
    """(stage keys, task parameters) exactly as ``Abstract`` makes them."""
    import tasks

    a = tasks.Abstract(mesh=mesh, preset=preset, set=overrides, out=tempfile.gettempdir())
    r = a.resolved
    if isinstance(r, Exception):
        raise r
    cfg, p = r
    from pipeline.stages import keys_for

    return keys_for(cfg, json.loads(p["externals"])), p


def run_one(stage: str, mesh: str, preset: str, overrides: str) -> int:
    """Child process: build one stage (its inputs must be done)."""
    import luigi

    import tasks

    _, p = _task(mesh, preset, overrides)
    ok = luigi.build([tasks.TASKS[stage](**p)], local_scheduler=True, workers=1, log_level="WARNING")
    return 0 if ok else 1


def _sample_tree(pid: int, stop: threading.Event, out: dict) -> None:
    try:
        import psutil
    except ImportError:
        return
    try:
        root = psutil.Process(pid)
    except psutil.NoSuchProcess:
        return
    while not stop.wait(0.1):
        total = 0
        try:
            procs = [root, *root.children(recursive=True)]
        except psutil.NoSuchProcess:
            break
        for q in procs:
            try:
                total += q.memory_info().rss
            except psutil.Error:
                pass
        out["peak"] = max(out.get("peak", 0), total)


def measure(stage: str, mesh: Path, preset: str, overrides: str, env: dict) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.preprocess", "--one", stage, "--meshes", str(mesh),
           "--preset", preset, "--set", overrides]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    stop, peak = threading.Event(), {}
    th = threading.Thread(target=_sample_tree, args=(proc.pid, stop, peak), daemon=True)
    th.start()
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    stop.set()
    th.join()
    log = proc.stdout.read() if proc.stdout else ""
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise RuntimeError(f"{stage} of {mesh} failed (exit {proc.returncode}):\n{log[-3000:]}")
    return {"process_seconds": round(wall, 2), "peak_rss_mb": round(peak.get("peak", 0) / 2**20, 1) or None,
            "max_rss_mb": round(usage.ru_maxrss / 1024, 1)}


def bench_mesh(mesh: Path, preset: str, overrides: str, cache: Path) -> dict:
    env = dict(os.environ, WIR3D_CACHE=str(cache))
    os.environ["WIR3D_CACHE"] = str(cache)  # the keys below are computed against the same cache
    keys, p = _task(str(mesh), preset, overrides)
    from pipeline.io.cache import stage_folder

    ext = json.loads(p["externals"])
    stages = [s for s in PRE if s in keys] + ["stage1"]
    out: dict = {"mesh": str(mesh), "stages": {}}
    for s in stages:
        m = measure(s, mesh, preset, overrides, env)
        info = json.loads((stage_folder(ext["mesh"], s, keys[s]) / "stage_info.json").read_text())
        out["stages"][s] = {"seconds": info.get("seconds"), **m}
        print(f"  {mesh.stem:>10} {s:>16} {info.get('seconds', 0):8.1f} s   (process {m['process_seconds']:.1f} s, "
              f"peak {m['peak_rss_mb'] or 0:.0f} MB)", flush=True)
    pre = sum(v["seconds"] or 0 for k, v in out["stages"].items() if k != "stage1")
    out["preprocessing_seconds"] = round(pre, 2)
    out["preprocessing_process_seconds"] = round(sum(v["process_seconds"] for k, v in out["stages"].items()
                                                     if k != "stage1"), 2)
    out["preprocessing_peak_rss_mb"] = max((v["peak_rss_mb"] or 0 for k, v in out["stages"].items()
                                            if k != "stage1"), default=None)
    out["goal_seconds"] = GOAL_SECONDS
    out["meets_goal"] = pre <= GOAL_SECONDS
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", nargs="+", default=["nefertiti", "spot"], help="shared mesh names or mesh files")
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--set", default="", help="config overrides, as for Abstract --set")
    ap.add_argument("--out", type=Path, default=None, help="JSON file (default benchmarks/results/preprocess*.json)")
    ap.add_argument("--cache", type=Path, default=None, help="keep the stage folders here (default: a temporary folder)")
    ap.add_argument("--one", default="", help=argparse.SUPPRESS)  # child process: one stage
    args = ap.parse_args(argv)
    if args.one:
        return run_one(args.one, str(mesh_path(args.meshes[0])), args.preset, args.set)
    out = args.out or REPO / "benchmarks" / "results" / (
        "preprocess.json" if args.preset == "cpu" and not args.set else f"preprocess-{args.preset}.json")
    results: dict = {"preset": args.preset, "set": args.set, "host": socket.gethostname(), "cores": os.cpu_count(),
                     "time": time.strftime("%Y-%m-%d %H:%M:%S"), "meshes": {}}
    print(f"preprocessing benchmark, preset {args.preset}, {os.cpu_count()} cores; goal: <= {GOAL_SECONDS:.0f} s "
          "for every preprocessing stage together", flush=True)
    for name in args.meshes:
        mesh = mesh_path(name)
        root = args.cache or Path(tempfile.mkdtemp(prefix="wir3d-preprocess-"))
        cache = root / mesh.stem
        if cache.exists():
            shutil.rmtree(cache)
        try:
            results["meshes"][mesh.stem] = bench_mesh(mesh, args.preset, args.set, cache)
        finally:
            if args.cache is None:
                shutil.rmtree(root, ignore_errors=True)
    print(f"\n{'mesh':>10} | {'preprocessing s':>15} | {'stage I s':>9} | {'peak MB':>8} | goal <= {GOAL_SECONDS:.0f} s")
    for name, r in results["meshes"].items():
        s1 = r["stages"]["stage1"]["seconds"] or 0
        print(f"{name:>10} | {r['preprocessing_seconds']:>15.1f} | {s1:>9.1f} | "
              f"{r['preprocessing_peak_rss_mb'] or 0:>8.0f} | {'met' if r['meets_goal'] else 'MISSED'}")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
