"""The texture frontier: how much texture the texture strokes can draw for how much geometric line F, each mesh's
curves with texture strokes off plus the first k strokes in the order the texture stage takes them, with no budget
and no geometric limit, scored by the binding metrics on the 24 novel views.

    python -m benchmarks.texture_probe --meshes spot bob [--candidates 80] [--every 4]

For each mesh the ``texture_off`` variant of ``benchmarks/quality.py`` is run (cached stages are reused). Its
colour edges (:func:`pipeline.stages.texture.colour_edges`) give ``--candidates`` chains
(:func:`pipeline.stages.texture.texture_curves`), ordered by :func:`pipeline.optimize.texture.add_texture_strokes`
(best exchange rate first, training views) with no budget and no geometric limit; every ``--every``-th k is scored.
The table (stdout, ``benchmarks/results/texture-probe-cpu.md`` and ``.json``) shows, per mesh, what the strokes cost
in geometric line F and buy in ``texture_recall`` and ``line_f_all``, and the most texture_recall any k reaches
with line F at most 0.03 below k = 0 (the acceptance bound of issue 23): where that is below a target, no number
of these strokes meets both. Measured at 7a9d772 with the unordered candidates, at 8759158 with the stage's order on
the albedo renders' lifted texture lines, at 16010cf on the colour edges (all 2026-12-18).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

from benchmarks.quality import REPO, ensure_run

SHOWN = ("line_f", "line_precision", "line_recall", "line_f_all", "texture_recall", "loop_rate", "turning")
#: the geometric line F the issue allows the texture to cost
BOUND = 0.03


def stroke_order(curves: torch.Tensor, cand: torch.Tensor, cfg, renders, points: np.ndarray) -> list[int]:
    """The candidates (indices into ``cand``) in the order the texture stage takes them, without its limits."""
    from pipeline.optimize.ink import ink_table
    from pipeline.optimize.texture import add_texture_strokes, drawn_points
    from pipeline.raster import stroke_width_px
    from pipeline.stages.texture import DRAW_RADIUS

    pool = torch.cat([curves, cand])
    width, tol = stroke_width_px(renders.res, cfg.render.line_width_at_512), cfg.stage2.coverage_floor_px
    geo = ink_table(pool, renders.cameras, renders.freestyle[:, 0].numpy(), width=width, tol_px=tol)
    chosen, _ = add_texture_strokes(geo, drawn_points(pool, points, DRAW_RADIUS), len(points), len(curves),
                                    max_new=len(cand), max_loss=np.inf)
    return [j - len(curves) for j in chosen]


def probe(name: str, n_cand: int, every: int, out_root: Path) -> tuple[list[dict], str]:
    from pipeline.geometry.distance import raycasting_scene
    from pipeline.render.curves import render_curves
    from pipeline.render.targets import load_metric_texture_lines, load_render_set
    from pipeline.stages.clean import load_clean_mesh
    from pipeline.stages.evaluate import line_metrics, texture_recall_metrics
    from pipeline.stages.render import has_appearance
    from pipeline.stages.texture import colour_edges, texture_curves

    run, cmd = ensure_run(name, "texture_off", out_root)
    cfg = run.cfg
    renders = load_render_set(run.stage_folder("render_train"))
    points = colour_edges(run.stage_folder("clean"))
    curves = run.curves.float()
    cand = texture_curves(points, n_cand, cfg.stage2, cfg.run.seed + 31 * 3, curves)
    order = stroke_order(curves, cand, cfg, renders, points) if len(cand) else []
    clean, novel_dir = run.stage_folder("clean"), run.stage_folder("render_novel")
    V, F, _ = load_clean_mesh(clean)
    scene = raycasting_scene(V, F)
    novel, tex = load_render_set(novel_dir), load_metric_texture_lines(novel_dir)
    rows = []
    for k in sorted(set(range(0, len(order) + 1, every)) | {len(order)}):
        c = torch.cat([curves, cand[order[:k]].float()])
        ink = render_curves(c, novel.cameras, width_at_512=cfg.render.line_width_at_512)
        m = line_metrics(cfg, scene, c, novel, ink, has_appearance(clean), tex)
        m.update(texture_recall_metrics(clean, c))
        rows.append({"mesh": Path(name).stem, "k": k, **{x: m.get(x) for x in SHOWN}})
        print(" ".join(f"{x}={v:.4f}" if isinstance(v, float) else f"{x}={v}" for x, v in rows[-1].items()), flush=True)
    return rows, cmd


def at_bound(rows: list[dict]) -> dict[str, dict]:
    """Per mesh: the row of the most texture_recall with line F at most :data:`BOUND` below k = 0's."""
    out: dict[str, dict] = {}
    for mesh in dict.fromkeys(r["mesh"] for r in rows):
        mine = [r for r in rows if r["mesh"] == mesh]
        ok = [r for r in mine if r["line_f"] >= mine[0]["line_f"] - BOUND and r["texture_recall"] is not None]
        out[mesh] = {"base": mine[0], "best": max(ok, key=lambda r: r["texture_recall"]) if ok else mine[0]}
    return out


def write(path: Path, rows: list[dict], cmds: list[str], argv: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    best = at_bound(rows)
    path.with_suffix(".json").write_text(json.dumps({"rows": rows, "at_bound": best, "commands": cmds}, indent=1))
    lines = ["# Texture frontier: the curves with texture strokes off plus the first k texture strokes (novel views)",
             "", f"Made by `python -m benchmarks.texture_probe {' '.join(argv)}` (the module docstring says how).", "",
             f"Most texture_recall with line F at most {BOUND} below k = 0 (the issue's bound), and twice k = 0's:", "",
             "| mesh | k = 0 texture_recall | twice that | best k | its texture_recall | its line F change |",
             "|---|---|---|---|---|---|"]
    for mesh, b in best.items():
        t0 = b["base"]["texture_recall"]
        lines.append(f"| {mesh} | {t0:.4f} | {2 * t0:.4f} | {b['best']['k']} | {b['best']['texture_recall']:.4f} | "
                     f"{b['best']['line_f'] - b['base']['line_f']:+.4f} |")
    lines += ["", "| mesh | k | " + " | ".join(s.replace("line_", "") for s in SHOWN) + " |",
              "|---|---|" + "---|" * len(SHOWN)]
    for r in rows:
        lines.append(f"| {r['mesh']} | {r['k']} | "
                     + " | ".join("" if r[s] is None else f"{r[s]:.4f}" for s in SHOWN) + " |")
    lines += ["", "Runs:", "", *[f"    {c}" for c in cmds], ""]
    path.with_suffix(".md").write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", nargs="+", default=["spot", "bob"])
    ap.add_argument("--candidates", type=int, default=80)
    ap.add_argument("--every", type=int, default=4)
    ap.add_argument("--out", default="results/quality")
    ap.add_argument("--table", default="benchmarks/results/texture-probe-cpu")
    a = ap.parse_args(argv)
    rows, cmds = [], []
    for name in a.meshes:
        r, cmd = probe(name, a.candidates, a.every, Path(a.out))
        rows += r
        cmds.append(cmd)
        write(REPO / a.table, rows, cmds, argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
