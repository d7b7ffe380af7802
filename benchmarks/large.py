"""A scan-sized mesh end to end: armadillo subdivided to ~1.9 M faces, each stage's seconds, wall time, peak memory.

    python -m benchmarks.large [--preset smoke|cpu ...] [--subdivisions 3 | --faces N] [--set "k=v ..."] [--no-run]

Builds the mesh once, deterministically (trimesh ``subdivide`` of ``../shared/meshes/armadillo/armadillo.obj``,
each pass x4 faces: 3 passes = 1.87 M faces, a 76 MB OBJ) under ``/tmp/wir3d-large/`` (not committed), then per
preset, one at a time, runs ``luigi --module tasks Abstract --mesh <it> --preset <preset>`` from an empty
``WIR3D_CACHE`` (``/tmp/wir3d-large/cache-<preset>``) under ``/usr/bin/time -v``. Prints the table of
:mod:`benchmarks.stage_times` (every stage's ``seconds`` and ``summary.timings`` sub-steps) with the wall time and two
peaks: ``/usr/bin/time``'s maximum resident set (the largest single process) and the largest sum of the proportional
set sizes of the run's process tree (PSS: a page shared by forked processes counts once, split between them; sampled
every 0.2 s: luigi's two workers run side by side), and the run's CPU
seconds (user + system, which a busy machine inflates far less than the wall time). Writes
``benchmarks/results/large-<preset>.json`` and ``.md``. ``--no-run`` only re-reads the folders and the log of the
last run (same cache; the wall time comes from its JSON). ``WIR3D_LARGE_DIR`` moves ``/tmp/wir3d-large``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shlex
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from benchmarks.stage_times import REPO, RESULTS, SHARED, read_profile, stage_folders, table

WORK = Path(os.environ.get("WIR3D_LARGE_DIR", "/tmp/wir3d-large"))
BASE_FACES = 29_170  # armadillo's faces: --faces picks the passes from it


def subdivisions_for(faces: int) -> int:
    """The fewest subdivide passes (x4 faces each) that take armadillo to at least ``faces`` faces."""
    return max(0, math.ceil(math.log(max(faces, 1) / BASE_FACES, 4)))


def build_mesh(subdivisions: int) -> Path:
    """``armadillo`` subdivided ``subdivisions`` times (trimesh's 1-to-4 midpoint split), written once as OBJ."""
    out = WORK / f"armadillo-sub{subdivisions}.obj"
    if out.is_file():
        return out
    import trimesh

    src = SHARED / "armadillo" / "armadillo.obj"
    m = trimesh.load(src, process=False, force="mesh")
    V, F = np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)
    for _ in range(subdivisions):
        V, F = trimesh.remesh.subdivide(V, F)
    WORK.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(f".tmp{os.getpid()}")
    with open(tmp, "w") as fh:
        fh.write(f"# armadillo subdivided {subdivisions}x (benchmarks/large.py)\n")
        np.savetxt(fh, V, fmt="v %.8f %.8f %.8f")
        np.savetxt(fh, F + 1, fmt="f %d %d %d")
    tmp.rename(out)
    print(f"built {out}: {len(V)} vertices, {len(F)} faces", flush=True)
    return out


def _tree_pss(pid: int) -> list[tuple[float, str]]:
    """(proportional set size MB, what it runs) of every process of the tree under ``pid`` (the stage processes
    luigi forks share the scheduling process's pages: their resident sets would count them once per process)."""
    import psutil

    try:
        p = psutil.Process(pid)
        procs = [p] + p.children(recursive=True)
    except psutil.Error:
        return []
    out = []
    for q in procs:
        try:
            cmd = " ".join(q.cmdline()[1:])
            out.append((q.memory_full_info().pss / 2**20, "blender worker" if "blender" in cmd else cmd[-60:]))
        except psutil.Error:
            pass
    return out


def time_v(log: Path) -> dict:
    """From a ``/usr/bin/time -v`` log: the peak resident set of the largest process (MB) and the CPU seconds (user +
    system) of the whole run, which, unlike the wall time, hardly depends on what else the machine runs."""
    text = log.read_text(errors="replace") if log.is_file() else ""

    def num(label: str) -> float | None:
        m = re.search(rf"{re.escape(label)}: ([\d.]+)", text)
        return float(m.group(1)) if m else None

    rss = num("Maximum resident set size (kbytes)")
    user, system = num("User time (seconds)"), num("System time (seconds)")
    return {"peak_rss_mb": None if rss is None else round(rss / 1024, 1),
            "cpu_s": None if user is None or system is None else round(user + system, 1)}


def run_preset(mesh: Path, preset: str, cache: Path, overrides: str) -> dict:
    """One ``Abstract`` run from an empty cache; returns wall seconds, the peaks (MB), the command and its rc."""
    shutil.rmtree(cache, ignore_errors=True)
    cache.mkdir(parents=True)
    cmd = ["/usr/bin/time", "-v", sys.executable, "-m", "luigi", "--module", "tasks", "Abstract", "--mesh", str(mesh),
           "--preset", preset, "--out", str(cache / "result")] + (["--set", overrides] if overrides else [])
    env = {**os.environ, "WIR3D_CACHE": str(cache), "PYTHONPATH": str(REPO)}
    log = cache / "run.log"
    t0 = time.perf_counter()
    with open(log, "w") as fh:
        proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=fh, stderr=subprocess.STDOUT)
        peak: list = [0.0, []]
        stop = threading.Event()

        def sample() -> None:
            while not stop.wait(0.2):
                procs = _tree_pss(proc.pid)
                total = sum(mb for mb, _ in procs)
                if total > peak[0]:
                    peak[0], peak[1] = total, [(round(mb), what) for mb, what in sorted(procs, reverse=True)]

        th = threading.Thread(target=sample, daemon=True)
        th.start()
        rc = proc.wait()
        stop.set()
        th.join()
    wall = time.perf_counter() - t0
    text = log.read_text(errors="replace")
    if rc != 0:
        tail = [ln for ln in text.splitlines() if "wir3d: error" in ln or "Error" in ln][-1:] or ["?"]
        raise SystemExit(f"wir3d: error: {shlex.join(cmd)} failed (rc {rc}, log {log}): {tail[0]}")
    return {"wall_s": round(wall, 1), **time_v(log),
            "peak_tree_pss_mb": round(peak[0], 1), "peak_tree_processes": peak[1][:6], "command": shlex.join(cmd),
            "load_avg_at_end": os.getloadavg()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", action="append", help="smoke and cpu by default (repeat for several)")
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--subdivisions", type=int, default=None, help="trimesh subdivide passes (default 3)")
    g.add_argument("--faces", type=int, default=None, help="at least this many faces (picks the passes)")
    ap.add_argument("--set", default="", dest="overrides", help="config overrides, as luigi's --set")
    ap.add_argument("--no-run", action="store_true", help="only re-read the stage folders of the last run")
    ap.add_argument("--note", default="", help="a line for the .md (e.g. the machine's load)")
    a = ap.parse_args(argv)
    subs = a.subdivisions if a.subdivisions is not None else 3 if a.faces is None else subdivisions_for(a.faces)
    mesh = build_mesh(subs)
    RESULTS.mkdir(parents=True, exist_ok=True)
    for preset in a.preset or ["smoke", "cpu"]:
        cache = WORK / f"cache-{preset}"
        out = RESULTS / f"large-{preset}.json"
        if a.no_run:
            if not out.is_file():
                raise SystemExit(f"wir3d: error: --no-run needs an earlier run's {out}")
            run = {k: v for k, v in json.loads(out.read_text()).items() if k not in ("stages", "table")}
            run.update({k: v for k, v in time_v(cache / "run.log").items() if v is not None})
        else:
            print(f"running {preset} on {mesh.name} (cache {cache}) ...", flush=True)
            run = run_preset(mesh, preset, cache, a.overrides)
        rows = read_profile(stage_folders(mesh, preset, a.overrides, cache))
        metrics = cache / "result" / "metrics.json"
        if metrics.is_file():  # the result's own record of every stage's seconds (the same numbers)
            secs = json.loads(metrics.read_text()).get("seconds") or {}
            for r in rows:
                r["seconds"] = secs.get(r["stage"], r["seconds"])
        tab = table(rows, run.get("wall_s"), run.get("peak_rss_mb"))
        tab += (f"\n\nCPU seconds of the run (user + system, all processes): {run.get('cpu_s')}; peak memory of the whole "
                f"process tree (PSS, sampled every 0.2 s): {run.get('peak_tree_pss_mb')} MB; load average at the end: "
                f"{', '.join(f'{x:.1f}' for x in run.get('load_avg_at_end') or ())}")
        print(tab, flush=True)
        faces = sum(1 for ln in open(mesh) if ln.startswith("f ")) if a.no_run is False else run.get("faces")
        rec = {"mesh": mesh.name, "subdivisions": subs, "faces": faces, "preset": preset, "set": a.overrides,
               **run, "note": a.note or run.get("note", ""), "stages": rows}
        out.write_text(json.dumps(rec, indent=1))
        md = (f"# {mesh.name} ({faces} faces), preset `{preset}`\n\n`python -m benchmarks.large --preset {preset}`"
              f"{' --set ' + shlex.quote(a.overrides) if a.overrides else ''}. {rec['note']}\n\n{tab}\n")
        out.with_suffix(".md").write_text(md)
        print(f"wrote {out.relative_to(REPO)} and .md", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
