"""Quality table: every metric of metrics.md per mesh for several methods, run side by side, plus the gallery.

    python -m benchmarks.quality --meshes spot cow --variants today new naive [--out results/quality]

Each (mesh, variant) is one ``luigi --module tasks Abstract`` run (cached stages are reused); the table goes to
``benchmarks/results/quality-cpu.md`` (and ``.json``) with the exact commands, and
``docs/gallery/<mesh>.png`` shows six turntable views of the ``new`` result's curves beside the surface render.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED = (REPO / ".." / "shared" / "meshes").resolve()

#: variant -> (preset, overrides); "today" is the method before the line-evidence work, by config
VARIANTS: dict[str, tuple[str, str]] = {
    "today": ("cpu", "stage1.init=furthest stage2.init=furthest stage1.w_fold=0 stage2.w_fold=0 "
                     "stage1.w_chamfer=1000 stage2.chamfer_radius=0 stage2.canny_targets=true "
                     "stage1.w_length=1 stage2.w_length=1 stage1.min_length=0.2 stage2.min_length=0.2 "
                     "stage1.w_coverage=0 stage2.w_coverage=0 stage2.select_swaps=0 stage2.polish_steps=0"),
    "new": ("cpu", ""),
    "iters2000": ("cpu", "stage2.iterations=2000"),
    "previous": ("cpu", "stage2.polish_steps=0"),
    "select": ("cpu", "stage2.select_lams=[0.0,2.0,5.0,10.0,20.0]"),
    "cover": ("cover", ""),
    "naive": ("naive_contours", ""),
    "one_stage": ("no_stage1", "stage2.w_adherence=0"),
    "3doodle": ("3doodle", ""),
    "interior": ("cpu", "mesh.remove_interior=false"),
    "texture_off": ("cpu", "stage2.texture_min_contrast=2"),   # no colour edge is salient: no texture candidate
    "strokes_off": ("cpu", "stage2.stroke_choice=false"),      # no final budgeted choice: the polished curves
}

#: the shared meshes whose file is not Y-up (../shared/meshes/README.md): run with ``--up`` so the views orbit upright
UP = {"horse": "z", "airplane": "z"}

COLUMNS = ["line_precision", "line_recall", "line_f", "line_precision_2px", "line_recall_2px",
           "line_precision_visible", "line_recall_visible", "line_f_visible", "line_precision_detail",
           "line_recall_detail", "line_precision_texture", "line_recall_texture", "line_precision_all",
           "line_recall_all", "line_f_all", "texture_recall", "n_texture_curves", "loop_rate", "turning", "crossings", "coverage", "precision", "line_chamfer",
           "n_curves", "naive_points"]


def mesh_path(name: str) -> Path:
    p = Path(name)
    return p if p.suffix else SHARED / name / f"{name}.obj"


def command(mesh: Path, variant: str, out: Path) -> list[str]:
    preset, over = VARIANTS[variant]
    cmd = [".venv/bin/luigi", "--module", "tasks", "Abstract", "--mesh", str(mesh), "--preset", preset,
           "--out", str(out)] + ([f"--up={UP[mesh.stem]}"] if mesh.stem in UP else [])
    return cmd + (["--set", over] if over else [])


def ensure_run(name: str, variant: str, out_root: Path):
    """Run (or reuse, from the cache) ``variant`` on mesh ``name`` into ``out_root/<stem>-<variant>`` and open
    the result (:func:`pipeline.apps.result.open_result`); the command, for the tables. A failed run is one
    ``wir3d: error:`` line."""
    from pipeline.apps.result import open_result

    out = out_root / f"{Path(name).stem}-{variant}"
    cmd = command(mesh_path(name), variant, out)
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"wir3d: error: {shlex.join(cmd)} failed: {(r.stderr.strip().splitlines() or ['?'])[-1]}")
    return open_result(REPO / out), shlex.join(cmd)


def gallery(result: Path, png: Path, n: int = 6) -> None:
    """Six turntable frames (curves beside the surface render) of ``result`` in a 2-column grid."""
    from PIL import Image

    gif = Image.open(result / "turntable.gif")
    idx = [round(i * gif.n_frames / n) for i in range(n)]
    frames = []
    for i in idx:
        gif.seek(i)
        frames.append(gif.convert("RGB").copy())
    w, h = frames[0].size
    sheet = Image.new("RGB", (2 * w, (n + 1) // 2 * h), "white")
    for k, f in enumerate(frames):
        sheet.paste(f, ((k % 2) * w, (k // 2) * h))
    png.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(png)


def write_table(a, rows: list[dict], cmds: list[str]) -> None:
    """The JSON and Markdown tables of the rows so far (rewritten after every run)."""
    table = Path(REPO / a.table)
    table.parent.mkdir(parents=True, exist_ok=True)
    table.with_suffix(".json").write_text(json.dumps({"rows": rows, "commands": cmds}, indent=1))
    lines = ["# Quality on novel views (preset cpu, weight-free line loss)", "",
             "Definitions: `../shared/notes/metrics.md`. Made by `python -m benchmarks.quality "
             + " ".join(["--meshes", *a.meshes, "--variants", *a.variants]) + "`; each row is the command listed below.",
             "", "| mesh | variant | stages s | " + " | ".join(c.replace("line_", "") for c in COLUMNS) + " |",
             "|---|---|---|" + "---|" * len(COLUMNS)]
    for row in rows:
        vals = []
        for c in COLUMNS:
            v = row.get(c)
            vals.append("" if v is None else (f"{v:.4f}" if isinstance(v, float) else str(v)))
        lines.append(f"| {row['mesh']} | {row['variant']} | {row.get('stages_s', '')} | " + " | ".join(vals) + " |")
    lines += ["", "Variants: " + "; ".join(f"`{k}` = preset `{p}`" + (f" with `--set \"{o}\"`" if o else "")
                                          for k, (p, o) in VARIANTS.items() if k in a.variants), "",
              "Commands:", "", *[f"    {c}" for c in cmds], ""]
    table.with_suffix(".md").write_text("\n".join(lines))


#: the eight meshes of the quality tables
QUALITY_MESHES = ["spot", "cow", "nefertiti", "fandisk", "bunny", "armadillo", "chair", "teapot"]


def merged_rows(files: list[str]) -> tuple[list[dict], list[str]]:
    """The rows and commands of the JSON tables ``files`` of earlier runs, in order."""
    rows, cmds = [], []
    for f in files:
        d = json.loads(Path(f).read_text())
        rows += d["rows"]
        cmds += d["commands"]
    return rows, cmds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", nargs="+", default=QUALITY_MESHES)
    ap.add_argument("--variants", nargs="+", default=["today", "new", "naive", "3doodle"], choices=list(VARIANTS))
    ap.add_argument("--out", default="results/quality")
    ap.add_argument("--table", default="benchmarks/results/quality-cpu")
    ap.add_argument("--no-gallery", action="store_true")
    ap.add_argument("--merge", nargs="+", help="write the table from these JSON files of earlier runs instead")
    a = ap.parse_args(argv)
    rows, cmds = merged_rows(a.merge) if a.merge else ([], [])
    if a.merge:
        a.meshes = sorted({r["mesh"] for r in rows}, key=[r["mesh"] for r in rows].index)
        a.variants = sorted({r["variant"] for r in rows}, key=[r["variant"] for r in rows].index)
        a.meshes_done = True
    for name in [] if a.merge else a.meshes:
        mesh = mesh_path(name)
        for v in a.variants:
            out = Path(a.out) / f"{Path(name).stem}-{v}"
            cmd = command(mesh, v, out)
            cmds.append(shlex.join(cmd))
            t0 = time.perf_counter()
            r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            row = {"mesh": Path(name).stem, "variant": v, "wall_s": round(wall, 1), "ok": r.returncode == 0}
            if r.returncode == 0:
                m = json.loads((REPO / out / "metrics.json").read_text())
                row.update({k: m.get(k) for k in COLUMNS})
                row["stage_seconds"] = m.get("seconds")
                row["stages_s"] = round(sum(v for v in (m.get("seconds") or {}).values() if v), 1)
                if v in ("new", "interior") and not a.no_gallery:  # the chair with its hidden interior: "before"
                    gallery(REPO / out, REPO / "docs" / "gallery" / f"{Path(name).stem}{'' if v == 'new' else '-interior'}.png")
            else:
                row["error"] = (r.stderr.strip().splitlines() or ["?"])[-1]
            rows.append(row)
            write_table(a, rows, cmds)
            print(" ".join(f"{k}={row.get(k)}" for k in ["mesh", "variant", "wall_s", "line_precision",
                                                          "line_recall", "loop_rate", "turning"]), flush=True)
    write_table(a, rows, cmds)
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
