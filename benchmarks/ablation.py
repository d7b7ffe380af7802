"""What each component of the ``cpu`` default buys: the default run side by side with the run that removes it alone.

    python -m benchmarks.ablation --meshes spot cow ... [--components polish swaps ...] [--out results/ablation]

Each (mesh, variant) is one ``luigi --module tasks Abstract`` run (the stages a removal does not touch come from
the cache, so removing the polish reruns only the polish and the evaluation). A component's cost in seconds is the
difference of the runs' summed stage seconds (``metrics.json`` ``seconds``: a cached stage counts the seconds it
took when it ran, so each sum is the cost of a run from an empty cache). The verdict follows the issue's rule: a
component whose removal costs less than 0.005 line F and 0.0003 coverage on average leaves the default. Writes
``benchmarks/results/ablation-cpu.md`` (and ``.json``) with the exact commands.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from pathlib import Path

from .quality import QUALITY_MESHES, REPO, mesh_path, merged_rows

#: component -> (what it is, the --set that removes it from the cpu default)
COMPONENTS: dict[str, tuple[str, str]] = {
    "texture": ("texture strokes (FinalStrokes' texture candidates)", "stage2.texture_min_contrast=2"),
    "strokes": ("the final budgeted choice of strokes (stage FinalStrokes)", "stage2.stroke_choice=false"),
    "polish": ("final polish (stage Polish)", "stage2.polish_steps=0"),
    "swaps": ("final choice: swaps with the pool (stage SelectCurves)", "stage2.select_swaps=0"),
    "mesh_contours": ("mesh contour generators in the final choice's pool", "stage2.select_mesh_contours=false"),
    "chords": ("chords through the worst-covered surface in the pool (off in cpu: the run adds it)",
               "stage2.select_chords=true"),
    "coverage_term": ("3D coverage term of stage II (and its guard)", "stage2.w_coverage=0"),
    "coverage_guard": ("precision guard of the coverage term", "stage2.coverage_floor=0"),
    "clamped_chamfer": ("chamfer clamp at 8 px (stage II)", "stage2.chamfer_radius=0"),
    "outline_starts": ("stage II starts on lifted outlines", "stage2.outline_share=0"),
    "outline_support": ("outline starts weighted by their support", "stage2.outline_support=0"),
    "evidence_starts": ("stage I starts on stable evidence chains", "stage1.init=furthest"),
    "fold_prior": ("fold prior (both stages)", "stages.w_fold=0"),
    "length_prior": ("length prior (both stages)", "stages.w_length=0"),
}
#: components measured here and then removed from the tree (their rows stay in the tables)
REMOVED = {"respawn": "respawn of dead curves (both stages)"}
#: components the cpu default leaves out: their run adds them, and a gain is what adding them buys
ADDED = {"chords"}
COLUMNS = ["line_f", "line_precision_visible", "coverage", "loop_rate", "turning"]
#: the removal of a component costing less than this (line F and visible precision, coverage) on average is within
#: noise, unless without it a mesh breaks the tangle bounds of issue 22 (loop rate, turning) that the default keeps
NOISE_F, NOISE_COVERAGE = 0.005, 0.0003
MAX_LOOP_RATE, MAX_TURNING = 0.02, 2.3


def run(mesh: str, variant: str, over: str, out_root: Path, preset: str) -> tuple[dict, str]:
    """One run's metrics (``ok`` False and ``error`` where it failed) and its command."""
    out = out_root / f"{Path(mesh).stem}-{variant}"
    cmd = [".venv/bin/luigi", "--module", "tasks", "Abstract", "--mesh", str(mesh_path(mesh)), "--preset", preset,
           "--out", str(out)] + (["--set", over] if over else [])
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    row: dict = {"mesh": Path(mesh).stem, "variant": variant, "ok": r.returncode == 0}
    if r.returncode == 0:
        m = json.loads((REPO / out / "metrics.json").read_text())
        row.update({k: m.get(k) for k in COLUMNS})
        row["n_curves"] = m.get("n_curves")
        row["seconds"] = round(sum(v for v in (m.get("seconds") or {}).values() if v), 1)
    else:
        row["error"] = (r.stderr.strip().splitlines() or ["?"])[-1]
    return row, shlex.join(cmd)


def summarize(rows: list[dict], components: list[str]) -> list[dict]:
    """Per component: the mean over meshes of (default - without it) for every column and the seconds."""
    base = {r["mesh"]: r for r in rows if r["variant"] == "default" and r["ok"]}
    out = []
    for c in components:
        pairs = [(base[r["mesh"]], r) for r in rows if r["variant"] == c and r["ok"] and r["mesh"] in base]
        if not pairs:
            continue
        sign = -1.0 if c in ADDED else 1.0   # with the component minus without it
        d = {k: sign * sum((b[k] or 0.0) - (w[k] or 0.0) for b, w in pairs) / len(pairs) for k in COLUMNS + ["seconds"]}
        worst_f = max(-sign * ((w["line_f"] or 0.0) - (b["line_f"] or 0.0)) for b, w in pairs)
        tangled = lambda r: (r["loop_rate"] or 0.0) > MAX_LOOP_RATE or (r["turning"] or 0.0) > MAX_TURNING  # noqa: E731
        untangles = any(tangled(w) and not tangled(b) for b, w in pairs)
        earns = (d["line_f"] >= NOISE_F or d["line_precision_visible"] >= NOISE_F
                 or -d["coverage"] >= NOISE_COVERAGE or untangles)
        verdict = ("earns its place: add it" if earns else "within noise: stays off") if c in ADDED else \
            (("keep (tangle bounds)" if untangles and d["line_f"] < NOISE_F else "keep") if earns
             else "within noise: leaves the default")
        out.append({"component": c, "meshes": len(pairs), **{f"gain_{k}": v for k, v in d.items()},
                    "best_f_without": worst_f, "verdict": verdict})
    return out


def write(table: Path, rows: list[dict], summary: list[dict], cmds: list[str], meshes: list[str]) -> None:
    table.parent.mkdir(parents=True, exist_ok=True)
    table.with_suffix(".json").write_text(json.dumps({"rows": rows, "summary": summary, "commands": cmds}, indent=1))
    fmt = lambda v: "" if v is None else (f"{v:+.4f}" if isinstance(v, float) else str(v))  # noqa: E731
    lines = ["# Ablation of the cpu default: each component removed alone", "",
             "Definitions: `../shared/notes/metrics.md` (novel views). Made by `python -m benchmarks.ablation --meshes "
             + " ".join(meshes) + " --components " + " ".join(s["component"] for s in summary) + "`; the commands are "
             "listed below. A gain is the value with the component minus the value without it, averaged over the "
             f"meshes (for coverage, loop rate and turning lower is better, so a negative gain is what the component "
             f"buys); seconds: what the component costs a run from an empty cache. Rule: a removal costing less than "
             f"{NOISE_F} line F, {NOISE_F} visible precision and {NOISE_COVERAGE} coverage is within noise, unless "
             f"without it a mesh breaks loop rate <= {MAX_LOOP_RATE} or turning <= {MAX_TURNING}.", "",
             "| component | what it is | meshes | line F | visible P | coverage | loop rate | turning | seconds | "
             "best F change without it | verdict |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in summary:
        what = COMPONENTS[s["component"]][0] if s["component"] in COMPONENTS else REMOVED[s["component"]]
        lines.append(f"| {s['component']} | {what} | {s['meshes']} | "
                     + " | ".join(fmt(s[f"gain_{k}"]) for k in COLUMNS) + f" | {s['gain_seconds']:+.1f} | "
                     + f"{s['best_f_without']:+.4f} | {s['verdict']} |")
    lines += ["", "Per run:", "", "| mesh | variant | " + " | ".join(COLUMNS) + " | n_curves | stage seconds |",
              "|---|---|" + "---|" * (len(COLUMNS) + 2)]
    for r in rows:
        vals = [("" if r.get(k) is None else f"{r[k]:.4f}") for k in COLUMNS]
        lines.append(f"| {r['mesh']} | {r['variant']} | " + " | ".join(vals)
                     + f" | {r.get('n_curves', '')} | {r.get('seconds', r.get('error', ''))} |")
    lines += ["", "Commands:", "", *[f"    {c}" for c in cmds], ""]
    table.with_suffix(".md").write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", nargs="+", default=QUALITY_MESHES)
    ap.add_argument("--components", nargs="+", default=list(COMPONENTS), choices=list(COMPONENTS) + list(REMOVED),
                    help="with --merge, also the removed components (REMOVED) whose rows the JSON holds")
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--out", default="results/ablation")
    ap.add_argument("--table", default="benchmarks/results/ablation-cpu")
    ap.add_argument("--merge", nargs="+", help="write the table from these JSON files of earlier runs instead")
    a = ap.parse_args(argv)
    rows, cmds = merged_rows(a.merge) if a.merge else ([], [])
    # component by component over all meshes (the defaults first): a cut-short run still has whole components
    gone = [c for c in a.components if c in REMOVED]
    if gone and not a.merge:
        ap.error(f"{', '.join(gone)}: removed from the tree; only --merge tables their earlier rows")
    jobs = [] if a.merge else [(m, "default", "") for m in a.meshes] + [(m, c, COMPONENTS[c][1])
                                                                        for c in a.components for m in a.meshes]
    for mesh, variant, over in jobs:
        row, cmd = run(mesh, variant, over, Path(a.out), a.preset)
        rows.append(row)
        cmds.append(cmd)
        write(REPO / a.table, rows, summarize(rows, a.components), cmds, a.meshes)
        print(" ".join(f"{k}={row.get(k)}" for k in ["mesh", "variant", "line_f", "coverage", "seconds"]), flush=True)
    write(REPO / a.table, rows, summarize(rows, a.components), cmds, sorted({r["mesh"] for r in rows}))
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
