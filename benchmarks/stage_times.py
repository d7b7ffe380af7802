"""Where the time of one run goes: every stage's wall seconds, when it ran, and the seconds of its sub-steps.

    python -m benchmarks.stage_times MESH [--preset cpu] [--set "k=v ..."] [--cache DIR] [--label NAME]
    python benchmarks/stage_times.py MESH ...

Runs ``luigi --module tasks Abstract`` on MESH (a path, or a name of ``../shared/meshes``) from an empty cache (a
new temporary folder, or ``--cache DIR`` to reuse one: cached stages then show the seconds they took when they
ran), measures the wall time and the peak resident memory of the run's processes, and reads every stage's
``stage_info.json`` (``seconds``, ``started``, ``summary.timings``). Prints the table and writes
``benchmarks/results/profile-<mesh>.json`` (``profile-<mesh>-<preset>.json`` for a preset other than cpu,
``profile-<mesh>-<label>.json`` with ``--label``, e.g. for a before / after pair; the repository keeps the current
file of each mesh and preset, the earlier ones are in git history). The JSON records the commit it ran at.
``--no-run`` only reads the folders of an earlier run (same command, same ``--cache``).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if __package__ in (None, ""):  # run as a script: make the repository root importable
    sys.path.insert(0, str(REPO))
RESULTS = REPO / "benchmarks" / "results"
SHARED = (REPO / ".." / "shared" / "meshes").resolve()


def mesh_path(name: str) -> Path:
    p = Path(name)
    return p if p.suffix else SHARED / name / f"{name}.obj"


def stage_folders(mesh: Path, preset: str, overrides: str, cache: Path) -> dict[str, Path]:
    """The cache folder of every stage of this run, by stage name (in pipeline order)."""
    os.environ["WIR3D_CACHE"] = str(cache)
    from pipeline.config import parse_overrides
    from pipeline.io.cache import stage_folder
    from pipeline.stages import keys_for
    from tasks import resolve_run

    cfg, ext, _, _ = resolve_run(str(mesh), preset, parse_overrides(overrides), "")
    keys = keys_for(cfg, ext)
    return {name: stage_folder(ext["mesh"], name, key) for name, key in keys.items()}


def read_profile(folders: dict[str, Path]) -> list[dict]:
    """One row per stage: name, seconds, started (s after the first stage started), sub-step timings."""
    rows = []
    for name, folder in folders.items():
        info = json.loads((folder / "stage_info.json").read_text()) if (folder / "stage_info.json").is_file() else {}
        rows.append({"stage": name, "seconds": info.get("seconds"), "started": info.get("started"),
                     "peak_mb": max(info.get("peak_rss_mb") or 0.0, info.get("peak_child_rss_mb") or 0.0) or None,
                     "timings": (info.get("summary") or {}).get("timings") or {}})
    t0 = min((r["started"] for r in rows if r["started"] is not None), default=None)
    for r in rows:
        r["started"] = None if r["started"] is None or t0 is None else round(r["started"] - t0, 1)
    return sorted(rows, key=lambda r: (r["started"] is None, r["started"] or 0.0))


def overhead(folders: dict[str, Path], launched: float, ended: float) -> dict[str, float | None]:
    """Seconds of the run outside every stage (epoch ``launched`` / ``ended`` of the command): before the first
    stage started (imports, checking the inputs, scheduling) and after the last one ended (the result folder:
    exports, report)."""
    spans = []
    for folder in folders.values():
        f = folder / "stage_info.json"
        if f.is_file():
            info = json.loads(f.read_text())
            if info.get("started") is not None and info.get("seconds") is not None:
                spans.append((info["started"], info["started"] + info["seconds"]))
    if not spans:
        return {"startup_s": None, "finish_s": None}
    return {"startup_s": round(min(a for a, _ in spans) - launched, 1), "finish_s": round(ended - max(b for _, b in spans), 1)}


def table(rows: list[dict], wall: float | None, peak_mb: float | None, outside: dict | None = None) -> str:
    lines = ["| stage | start s | seconds | peak MB | sub-steps (s) |", "|---|---|---|---|---|"]
    for r in rows:
        sub = ", ".join(f"{k} {v:.1f}" for k, v in r["timings"].items() if isinstance(v, (int, float)))
        start = "" if r["started"] is None else f"{r['started']:.1f}"
        sec = "" if r["seconds"] is None else f"{r['seconds']:.1f}"
        peak = "" if not r.get("peak_mb") else f"{r['peak_mb']:.0f}"
        lines.append(f"| {r['stage']} | {start} | {sec} | {peak} | {sub} |")
    total = sum(r["seconds"] or 0.0 for r in rows)
    lines.append(f"| **sum of stages** | | {total:.1f} | | |")
    for key, what in (("startup_s", "before the first stage (imports, input checks, scheduling)"),
                      ("finish_s", "after the last stage (the result folder: exports, report)")):
        if outside and outside.get(key) is not None:
            lines.append(f"| *{key[:-2]}* | | {outside[key]:.1f} | | {what} |")
    if wall is not None:
        lines.append(f"| **wall** | | {wall:.1f} | {peak_mb:.0f} | peak RSS of the run's processes |")
    return "\n".join(lines)


def result_name(mesh: str, preset: str, label: str = "") -> str:
    """``profile-<mesh>.json`` (preset cpu), ``profile-<mesh>-<preset>.json``, or ``profile-<mesh>-<label>.json``."""
    suffix = label or ("" if preset == "cpu" else preset)
    return f"profile-{mesh}{'-' + suffix if suffix else ''}.json"


def _commit() -> str:
    r = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True)
    return r.stdout.strip() if r.returncode == 0 else ""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mesh")
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--set", default="", dest="overrides")
    ap.add_argument("--cache", default="", help="cache folder (default: a new empty one)")
    ap.add_argument("--label", default="", help="name of the JSON (default: the preset, none for cpu)")
    ap.add_argument("--no-run", action="store_true", help="only read the stage folders of an earlier run")
    a = ap.parse_args(argv)
    mesh = mesh_path(a.mesh)
    if not mesh.is_file():
        raise SystemExit(f"wir3d: error: mesh not found: {mesh}")
    if a.no_run and not a.cache:
        raise SystemExit("wir3d: error: --no-run needs the --cache of the earlier run")
    cache = Path(a.cache or tempfile.mkdtemp(prefix="wir3d-profile-")).resolve()
    wall = peak_mb = None
    cmd = [str(REPO / ".venv" / "bin" / "luigi"), "--module", "tasks", "Abstract", "--mesh", str(mesh),
           "--preset", a.preset, "--out", str(cache / "result")] + (["--set", a.overrides] if a.overrides else [])
    launched = ended = None
    if not a.no_run:
        t0, launched = time.perf_counter(), time.time()
        r = subprocess.run(cmd, cwd=REPO, env={**os.environ, "WIR3D_CACHE": str(cache)}, capture_output=True,
                           text=True)
        wall, ended = time.perf_counter() - t0, time.time()
        if r.returncode != 0:
            raise SystemExit(f"wir3d: error: {shlex.join(cmd)} failed: {(r.stderr.strip().splitlines() or ['?'])[-1]}")
        # the largest resident set of any process of the run (KiB on Linux)
        peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    folders = stage_folders(mesh, a.preset, a.overrides, cache)
    rows = read_profile(folders)
    outside = overhead(folders, launched, ended) if launched is not None else {}
    print(table(rows, wall, peak_mb, outside))
    RESULTS.mkdir(parents=True, exist_ok=True)
    out = RESULTS / result_name(mesh.stem, a.preset, a.label)
    out.write_text(json.dumps({"mesh": str(mesh.name), "preset": a.preset, "set": a.overrides, "command": shlex.join(cmd),
                               "commit": _commit(), "date": time.strftime("%Y-%m-%d"), "wall_s": wall,
                               "peak_rss_mb": peak_mb, **outside, "stages": rows}, indent=1))
    print(f"wrote {out.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
