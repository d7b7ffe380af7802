"""Abstraction control, measured: the same meshes at several levels N (``--curves``), a table and a picture per mesh.

    python -m benchmarks.levels [--meshes spot cow ...] [--levels 10 20 40 80] [--out results/levels]

Each (mesh, N) is one ``Abstract`` run of preset ``cpu`` with ``--curves N`` (the stages that do not depend on N
come from the cache). The table (``benchmarks/results/levels-cpu.md`` and ``.json``) has, per run, the strokes
drawn (texture strokes among them), line precision / recall / F, the line F of the geometric strokes alone
(``line_f_geometric``: the texture strokes left out, scored like line F on the same novel views), texture_recall,
the Stroke value numbers, the tangle and the wall seconds of the command (cached stages cost nothing); then the
checks of the levels (line precision at the lowest level no lower than at 40 less 0.02, line F rising from the
lowest level to 40, loop rate <= 0.02 and turning <= 2.3 at every level). ``docs/gallery/levels-<mesh>.png`` is the paper's figure: the same three novel
views in rows, one column per N, geometric strokes black and texture strokes purple over the faded surface.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.quality import QUALITY_MESHES, REPO, SHARED, UP

#: the seven textured meshes of the texture tables (the demo cat: ``make demo``'s toy, built if missing)
TEXTURED = ["spot", "bob", "blub", "demo", "duck", "cesium_milk_truck", "fox"]
DEMO = REPO / "results" / "demo-mesh" / "demo.obj"
COLUMNS = ["n_curves", "n_texture_curves", "line_precision", "line_recall", "line_f", "line_f_geometric",
           "texture_recall", "idle_strokes", "stroke_gain_min", "loop_rate", "turning", "crossings", "coverage"]
AZIMUTHS = (15.0, 135.0, 255.0)
TEXTURE_COLOUR = np.array([0.56, 0.27, 0.68])


def mesh_path(name: str) -> Path:
    if name == "demo":
        if not DEMO.is_file():
            subprocess.run([sys.executable, "-m", "pipeline.mesh.procedural", "demo", str(DEMO.parent)], cwd=REPO,
                           check=True, capture_output=True)
        return DEMO
    p = Path(name)
    if p.suffix:
        return p
    folder = SHARED / name
    return next((f for ext in (".obj", ".glb") for f in sorted(folder.glob(f"*{ext}"))), folder / f"{name}.obj")


def command(mesh: Path, n: int, out: Path, extra: str = "") -> list[str]:
    cmd = [".venv/bin/luigi", "--module", "tasks", "Abstract", "--mesh", str(mesh), "--preset", "cpu",
           "--curves", str(n), "--out", str(out)] + ([f"--up={UP[mesh.stem]}"] if mesh.stem in UP else [])
    return cmd + (["--set", extra] if extra else [])


def geometric_line_f(run) -> float | None:
    """Line F of the result's strokes that are not texture strokes, on its novel views (metrics.md line F)."""
    from pipeline.evaluate.lines import line_scores
    from pipeline.render.curves import render_curves
    from pipeline.render.targets import load_render_set

    tex = set(((run.metrics.get("stage2") or {}).get("texture_strokes") or {}).get("texture_curves", []))
    keep = [i for i in range(len(run.curves)) if i not in tex]
    if not keep:
        return None
    novel = load_render_set(run.made_folder("render_novel"))
    ink = render_curves(run.curves[keep].float(), novel.cameras, width_at_512=run.cfg.render.line_width_at_512)
    return float(line_scores(list(ink[:, 0].numpy()), list(novel.freestyle[:, 0].numpy()), taus=(4.0,))["line_f"])


def picture(runs: list[tuple[int, object]], png: Path) -> None:
    """Three novel views (rows) of each level's result (columns), strokes over the faded surface."""
    import torch
    from PIL import Image, ImageDraw

    from pipeline.export.turntable import turntable_ink
    from pipeline.geometry.distance import raycasting_scene
    from pipeline.render.targets import load_render_set
    from pipeline.stages.clean import load_clean_mesh

    first = runs[0][1]
    novel = load_render_set(first.made_folder("render_novel"))
    V, F, _ = load_clean_mesh(first.made_folder("clean"))
    scene = raycasting_scene(V, F)
    views = [min(range(len(novel.cameras)), key=lambda i: abs(novel.cameras[i].elev - 20.0)
                 + abs((novel.cameras[i].azim - a + 180.0) % 360.0 - 180.0)) for a in AZIMUTHS]
    cams = [novel.cameras[i].with_res(256) for i in views]
    base = novel.surface
    side = 256
    page = Image.new("RGB", (side * len(runs), side * len(views) + 20), "white")
    draw = ImageDraw.Draw(page)
    for col, (n, run) in enumerate(runs):
        tex = set(((run.metrics.get("stage2") or {}).get("texture_strokes") or {}).get("texture_curves", []))
        curves = run.curves.float()
        is_tex = torch.tensor([i in tex for i in range(len(curves))], dtype=torch.bool)
        inks = {}
        for key, m in (("geo", ~is_tex), ("tex", is_tex)):
            inks[key] = turntable_ink(curves[m], cams, scene, run.cfg.render.line_width_at_512, 0.3)[:, 0].numpy() \
                if bool(m.any()) else np.zeros((len(cams), side, side))
        for row, i in enumerate(views):
            img = np.asarray(Image.fromarray((base[i].permute(1, 2, 0).numpy() * 255).astype(np.uint8))
                             .resize((side, side)), np.float64) / 255.0 * 0.25 + 0.75
            for key, colour in (("geo", np.zeros(3)), ("tex", TEXTURE_COLOUR)):
                a = inks[key][row][..., None]
                img = img * (1 - a) + colour * a
            page.paste(Image.fromarray((np.clip(img, 0, 1) * 255).astype(np.uint8)), (col * side, 20 + row * side))
        draw.text((col * side + 6, 4), f"N = {n}: {len(curves)} strokes ({len(tex)} texture)", fill=(0, 0, 0))
    png.parent.mkdir(parents=True, exist_ok=True)
    page.save(png)


def checks(rows: list[dict]) -> list[str]:
    """The levels' checks per mesh (module docstring), as table lines."""
    out = []
    for mesh in dict.fromkeys(r["mesh"] for r in rows):
        by = {r["n"]: r for r in rows if r["mesh"] == mesh and r.get("ok")}
        if 40 not in by or len(by) < 2:
            continue
        low = by[min(by)]
        p_ok = low["line_precision"] >= by[40]["line_precision"] - 0.02
        f_ok = low["line_f"] < by[40]["line_f"]
        tangle = all((r["loop_rate"] or 0) <= 0.02 and (r["turning"] or 0) <= 2.3 for r in by.values())
        out.append(f"| {mesh} | {low['line_precision']:.3f} / {by[40]['line_precision']:.3f} {'yes' if p_ok else 'NO'} | "
                   f"{low['line_f']:.3f} -> {by[40]['line_f']:.3f} {'yes' if f_ok else 'NO'} | "
                   f"{max(r['loop_rate'] for r in by.values()):.4f} / {max(r['turning'] for r in by.values()):.2f} "
                   f"{'yes' if tangle else 'NO'} |")
    return out


def write_table(a, rows: list[dict], cmds: list[str]) -> None:
    table = REPO / a.table
    table.parent.mkdir(parents=True, exist_ok=True)
    table.with_suffix(".json").write_text(json.dumps({"rows": rows, "commands": cmds}, indent=1))
    lines = ["# Abstraction levels (preset cpu, weight-free line loss)", "",
             "Definitions: `../shared/notes/metrics.md`; `line_f_geometric`: line F of the strokes that are not texture "
             "strokes. Made by `python -m benchmarks.levels " + " ".join(["--meshes", *a.meshes, "--levels",
                                                                           *map(str, a.levels)]) + "`.", "",
             "| mesh | N | wall s | " + " | ".join(c.replace("line_", "") for c in COLUMNS) + " |",
             "|---|---|---|" + "---|" * len(COLUMNS)]
    for r in rows:
        vals = ["" if r.get(c) is None else (f"{r[c]:.4f}" if isinstance(r[c], float) else str(r[c])) for c in COLUMNS]
        cell = r.get("wall_s") if r.get("ok") else r.get("error", "")
        lines.append(f"| {r['mesh']} | {r['n']} | {cell} | " + " | ".join(vals) + " |")
    lines += ["", f"Checks (lowest level against N = 40): precision P(N={min(a.levels)}) >= P(40) - 0.02; line F rises "
                  f"from N = {min(a.levels)} to 40; loop rate <= 0.02 and turning <= 2.3 at every N:", "",
              "| mesh | precision low / 40 | line F low -> 40 | worst loop rate / turning |", "|---|---|---|---|",
              *checks(rows), "", "Commands:", "", *[f"    {c}" for c in cmds], ""]
    table.with_suffix(".md").write_text("\n".join(lines))


def merge(a) -> int:
    """The table of the rows of earlier runs' JSON tables (``--merge``; the last row of a mesh and level wins), in
    the order of ``--meshes`` and ``--levels``, and each mesh's picture from those rows' result folders."""
    from pipeline.apps.result import open_result

    found: dict[tuple[str, int], tuple[dict, str]] = {}
    for f in a.merge:
        d = json.loads(Path(f).read_text())
        for row, cmd in zip(d["rows"], d["commands"]):
            found[(row["mesh"], row["n"])] = (row, cmd)
    stems = [mesh_path(m).stem for m in a.meshes]
    keys = sorted(found, key=lambda k: (stems.index(k[0]) if k[0] in stems else len(stems), k[1]))
    keys = [k for k in keys if k[0] in stems and k[1] in a.levels]
    rows, cmds = [found[k][0] for k in keys], [found[k][1] for k in keys]
    write_table(a, rows, cmds)
    if not a.no_gallery:
        for stem in dict.fromkeys(r["mesh"] for r in rows):
            runs = []
            for r, c in zip(rows, cmds):
                if r["mesh"] == stem and r.get("ok"):
                    argv = shlex.split(c)
                    runs.append((r["n"], open_result(REPO / argv[argv.index("--out") + 1])))
            if runs:
                picture(runs, REPO / "docs" / "gallery" / f"levels-{stem}.png")
    return 0


def main(argv: list[str] | None = None) -> int:
    from pipeline.apps.result import open_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", nargs="+", default=list(dict.fromkeys(QUALITY_MESHES + TEXTURED)))
    ap.add_argument("--levels", nargs="+", type=int, default=[10, 20, 40, 80])
    ap.add_argument("--out", default="results/levels")
    ap.add_argument("--table", default="benchmarks/results/levels-cpu")
    ap.add_argument("--set", default="", help="config overrides for every run")
    ap.add_argument("--no-gallery", action="store_true")
    ap.add_argument("--merge", nargs="+", help="write the table (and the pictures) from these JSON tables of earlier "
                    "runs instead, the last row of each mesh and level winning")
    a = ap.parse_args(argv)
    if a.merge:
        return merge(a)
    rows, cmds = [], []
    for name in a.meshes:
        mesh = mesh_path(name)
        runs = []
        for n in a.levels:
            out = Path(a.out) / f"{mesh.stem}-N{n}"
            cmd = command(mesh, n, out, a.set)
            cmds.append(shlex.join(cmd))
            t0 = time.perf_counter()
            r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
            row = {"mesh": mesh.stem, "n": n, "wall_s": round(time.perf_counter() - t0, 1), "ok": r.returncode == 0}
            if r.returncode == 0:
                run = open_result(REPO / out)
                row.update({k: run.metrics.get(k) for k in COLUMNS if k != "line_f_geometric"})
                row["line_f_geometric"] = geometric_line_f(run)
                row["stage_seconds"] = run.metrics.get("seconds")
                row["stages_s"] = round(sum(v for v in (run.metrics.get("seconds") or {}).values() if v), 1)
                runs.append((n, run))
            else:
                row["error"] = (r.stderr.strip().splitlines() or ["?"])[-1]
            rows.append(row)
            write_table(a, rows, cmds)
            print(" ".join(f"{k}={row.get(k)}" for k in ["mesh", "n", "wall_s", "n_curves", "line_precision",
                                                          "line_f", "texture_recall", "idle_strokes"]), flush=True)
        if runs and not a.no_gallery:
            picture(runs, REPO / "docs" / "gallery" / f"levels-{mesh.stem}.png")
    write_table(a, rows, cmds)
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
