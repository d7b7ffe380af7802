"""The crossings ceiling of a many-part shape: how few crossings can strokes that lie on the shape's own lines
have at a given visible line recall?

    python -m benchmarks.crossings RESULT [RESULT ...] [--budgets 10 20 30 40] [--table benchmarks/results/crossings-cpu]

For each result (run with ``WIR3D_CACHE`` pointing at its cache) the candidates are those of its final choice's
pool that lie on the surface (``pool.npz``: lifted outlines, stable-evidence chains, pieces of the mesh's contour
generators; ``benchmarks/parts.py`` measures them on the surface), and, as a second pool, the same with the run's
final curves added. An oracle chooses on the 24 *novel* views themselves, the evaluation's own views: greedy by line
F against their visible-line drawings (512², 4 px), one curve at a time up to the largest budget, so the set at each
budget is the first that many curves (:func:`pipeline.optimize.select.greedy_select`). Each prefix is scored by the
binding metrics (crossings, visible precision / recall, loop rate: ``benchmarks.frontier.novel_scores``). No run
may see these views: where even this choice has more crossings at a visible recall than a bound allows, a choice of
strokes on the shape's lines is not expected to meet both (it is greedy, not exhaustive). The run itself is the
first row of each result.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
SHOWN = ["crossings", "line_precision_visible", "line_recall_visible", "loop_rate", "turning", "line_f"]


def prefix_sets(order: list[int], budgets: list[int]) -> list[tuple[int, list[int]]]:
    """The greedy ``order``'s first ``b`` candidates for each budget ``b`` it reaches (ascending)."""
    return [(b, order[:b]) for b in sorted(set(budgets)) if b <= len(order)]


def ceiling(result: Path, budgets: list[int]) -> list[dict]:
    from benchmarks.frontier import novel_scores
    from pipeline.apps.result import open_result
    from pipeline.evaluate.lines import MAIN_TOL_PX
    from pipeline.geometry.distance import raycasting_scene
    from pipeline.optimize.select import greedy_select, ink_table
    from pipeline.raster import stroke_width_px
    from pipeline.render.targets import load_render_set
    from pipeline.stages.clean import load_clean_mesh
    from pipeline.stages.pool import read_pool

    run = open_result(result)
    novel = load_render_set(run.made_folder("render_novel"))
    V, F, _ = load_clean_mesh(run.made_folder("clean"))
    scene = raycasting_scene(V, F)
    raw, _, _, _ = read_pool(run.made_folder("pool"))
    on_surface = {k: v for k, v in raw.items() if k in ("outline", "evidence", "mesh")}
    rows = [{"result": str(result), "set": "run", "n": len(run.curves),
             **{k: v for k, v in novel_scores(run, run.curves.float(), V, F, novel, scene).items() if k in SHOWN}}]
    print(_line(rows[-1]), flush=True)
    width = stroke_width_px(novel.res, run.cfg.render.line_width_at_512)
    for label, parts in (("pool", on_surface), ("pool + run", {**on_surface, "run": run.curves.float()})):
        cand = torch.cat([v.float() for v in parts.values()])
        src = [k for k, v in parts.items() for _ in range(len(v))]
        table = ink_table(cand, novel.cameras, novel.freestyle_visible[:, 0].numpy(), tol_px=MAIN_TOL_PX, width=width)
        order = greedy_select(table, None, max(budgets))
        for b, chosen in prefix_sets(order, budgets):
            row = {"result": str(result), "set": f"oracle {label}", "n": b,
                   "sources": {s: sum(src[i] == s for i in chosen) for s in dict.fromkeys(src)},
                   **{k: v for k, v in novel_scores(run, cand[chosen], V, F, novel, scene).items() if k in SHOWN}}
            rows.append(row)
            print(_line(row), flush=True)
    return rows


def _line(row: dict) -> str:
    return f"{Path(row['result']).name:24s} {row['set']:18s} n={row['n']:3d} " + " ".join(
        f"{k.replace('line_', '')}={row[k]:.3f}" for k in SHOWN)


def write(table: Path, rows: list[dict], argv: list[str]) -> None:
    table.parent.mkdir(parents=True, exist_ok=True)
    table.with_suffix(".json").write_text(json.dumps({"rows": rows, "argv": argv}, indent=1))
    lines = ["# Crossings ceiling of the many-part meshes (oracle on the novel views; preset cpu)", "",
             "Made by `python -m benchmarks.crossings " + " ".join(argv) + "` (module docstring: what the oracle "
             "is and why it is a ceiling, not a method).", "",
             "| result | set | n | " + " | ".join(c.replace("line_", "") for c in SHOWN) + " | sources |",
             "|---|---|---|" + "---|" * len(SHOWN) + "---|"]
    for r in rows:
        src = ", ".join(f"{k} {v}" for k, v in (r.get("sources") or {}).items() if v)
        lines.append(f"| {Path(r['result']).name} | {r['set']} | {r['n']} | "
                     + " | ".join(f"{r[k]:.3f}" for k in SHOWN) + f" | {src} |")
    table.with_suffix(".md").write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+")
    ap.add_argument("--budgets", nargs="+", type=int, default=[10, 20, 30, 40])
    ap.add_argument("--table", default="benchmarks/results/crossings-cpu")
    a = ap.parse_args(argv)
    rows = [r for res in a.results for r in ceiling(Path(res), a.budgets)]
    write(REPO / a.table, rows, argv)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
