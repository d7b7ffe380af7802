"""The precision / coverage frontier: how far a run's line precision and coverage can be traded by choosing
its curves from an over-complete pool (``pipeline/optimize/select.py``), scored on the novel views.

    python -m benchmarks.frontier --meshes spot teapot bunny cow [--lams 0 2 5 10 20] [--betas 1 0.6]

For each mesh the ``new`` variant of ``benchmarks/quality.py`` is run (cached stages are reused). Its pool:
the run's own curves, the lifted outlines of all 16 key views, up to 400 stable-evidence chains, the naive
contour chains, surface-hugging chords through the parts of the surface the run covers worst
(:func:`pipeline.optimize.select.coverage_candidates`) and up to 400 pieces of the mesh's contour generators
for the training views (:func:`pipeline.evidence.contours.mesh_contour_curves`). Greedy selection of as many
curves as the run has maximises ``F_beta - lam * coverage`` on the training views (``beta`` < 1 trades recall,
not precision, for coverage); every selected set, and the run itself, is scored by the binding metrics on the
24 novel views.
Table on stdout and in ``benchmarks/results/frontier-cpu.md`` (and ``.json``).

    python -m benchmarks.frontier --oracle --meshes spot teapot bunny --table benchmarks/results/frontier-oracle-cpu

``--oracle`` selects on the 24 *novel* views themselves (at 512², 4 px, the binding metric's tolerance) instead
of the training views, and refines each ``beta`` = 1 set by :func:`pipeline.optimize.select.swap_refine`:
a ceiling of what any choice from this pool could score on the evaluation, not a method (no run may see those
views). Where even the oracle misses a bound, a final choice from the pool is not expected to meet it (the
oracle is greedy search and swaps, not exhaustive).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.quality import REPO, ensure_run

#: the acceptance bounds of issue 7 a row is checked against
BOUNDS = {"line_precision": (">=", 0.70), "line_recall": (">=", 0.80), "line_precision_visible": (">=", 0.65),
          "loop_rate": ("<=", 0.05), "turning": ("<=", 2.5), "coverage": ("<=", 0.006)}
SHOWN = ["line_precision", "line_recall", "line_f", "line_precision_visible", "loop_rate", "turning", "coverage"]


def pool(run, renders, ev: dict, surface: np.ndarray, mesh: tuple) -> tuple[torch.Tensor, list[str]]:
    """(N, 4, 3) candidates and their source: the run's curves first, then the stage's raw candidates from
    its training ``renders`` and evidence (:func:`pipeline.stages.select.raw_candidates`: outlines, evidence,
    contours), chords through the parts of ``surface`` (P, 3) the run's curves cover worst and the contour
    generators of the ``mesh`` (V, F)."""
    from pipeline.optimize.select import surface_distances
    from pipeline.stages.select import raw_candidates

    worst = surface_distances(run.curves.float(), surface).min(axis=0)
    parts = {"run": run.curves.float(),
             **raw_candidates(run.cfg, 2, renders, ev, contours=True, chords=(surface, worst), mesh=mesh)}
    curves = torch.cat(list(parts.values()))
    return curves, [k for k, v in parts.items() for _ in range(len(v))]


def novel_scores(run, curves: torch.Tensor, V, F, novel, scene) -> dict[str, float]:
    """Every line metric, the tangle statistics and the coverage of ``curves`` on the run's ``novel`` views
    (its render set) and cleaned mesh ``V``, ``F`` (``scene``: its raycasting scene)."""
    from pipeline.evaluate.geometry import coverage
    from pipeline.render.curves import render_curves
    from pipeline.stages.evaluate import line_metrics

    ink = render_curves(curves, novel.cameras, width_at_512=run.cfg.render.line_width_at_512)
    out = line_metrics(run.cfg, scene, curves, novel, ink)
    out["coverage"] = float(coverage(V, F, curves.double()))
    return out


def meets(row: dict) -> str:
    bad = [k for k, (op, b) in BOUNDS.items()
           if row.get(k) is None or (row[k] < b if op == ">=" else row[k] > b)]
    return "all" if not bad else "fails " + ", ".join(k.replace("line_", "") for k in bad)


def frontier(name: str, lams: list[float], betas: list[float], out_root: Path, oracle: bool = False
             ) -> tuple[list[dict], str]:
    from pipeline.evaluate.lines import MAIN_TOL_PX
    from pipeline.evidence.stability import read_evidence
    from pipeline.geometry.distance import raycasting_scene
    from pipeline.geometry.sampling import sample_surface
    from pipeline.optimize.select import greedy_select, ink_table, set_scores, surface_distances, swap_refine
    from pipeline.raster import stroke_width_px
    from pipeline.render.targets import load_render_set
    from pipeline.stages.clean import load_clean_mesh

    run, cmd = ensure_run(name, "new", out_root)
    t0 = time.perf_counter()
    train = load_render_set(run.stage_folder("render_train"))
    novel = load_render_set(run.stage_folder("render_novel"))
    V, F, _ = load_clean_mesh(run.stage_folder("clean"))
    scene = raycasting_scene(V, F)  # built once: every set is scored on the same mesh
    surface = np.asarray(sample_surface(V, F, n=20000, seed=run.cfg.run.seed))
    cand, src = pool(run, train, read_evidence(run.stage_folder("evidence") / "evidence.npz"), surface, (V, F))
    views = novel if oracle else train  # the oracle chooses on the evaluation's own views
    table = ink_table(cand, views.cameras, views.freestyle[:, 0].numpy(),
                      tol_px=MAIN_TOL_PX if oracle else run.cfg.stage2.coverage_floor_px,
                      width=stroke_width_px(views.res, run.cfg.render.line_width_at_512))
    d2 = surface_distances(cand, surface)
    n = len(run.curves)

    def pick(lam: float, beta: float) -> list[int]:
        chosen = greedy_select(table, d2, n, lam, beta)
        if oracle and beta == 1:
            chosen, _ = swap_refine(table, d2, chosen, p_min=0.0, c_max=np.inf, lam=lam, max_swaps=30)
        return chosen

    kind = "oracle" if oracle else "greedy"
    sets = [("run", list(range(n)))] + [
        (f"{kind} lam {lam:g}" + (f" beta {beta:g}" if beta != 1 else ""), pick(lam, beta))
        for beta in betas for lam in lams]
    rows = []
    for label, chosen in sets:
        tr = {} if oracle else set_scores(table, d2, chosen)  # the oracle's table holds no training views
        row = {"mesh": Path(name).stem, "set": label, "train_precision": tr.get("precision"),
               "train_recall": tr.get("recall"), "train_coverage": tr.get("coverage"),
               "sources": {s: sum(src[i] == s for i in chosen) for s in dict.fromkeys(src)},
               **{k: v for k, v in novel_scores(run, cand[chosen], V, F, novel, scene).items() if k in SHOWN}}
        row["meets"] = meets(row)
        rows.append(row)
        print(f"{row['mesh']:10s} {label:24s} " + " ".join(f"{k.replace('line_', '')}={row[k]:.4f}" for k in SHOWN)
              + f"  {row['meets']}", flush=True)
    print(f"{Path(name).stem}: pool {len(cand)} curves, {time.perf_counter() - t0:.0f} s", flush=True)
    return rows, cmd


def write(path: Path, rows: list[dict], cmds: list[str], argv: list[str], oracle: bool = False) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.with_suffix(".json").write_text(json.dumps({"rows": rows, "commands": cmds}, indent=1))
    head = "| mesh | set | train P / R / cov | " + " | ".join(k.replace("line_", "") for k in SHOWN) + " | sources | bounds |"
    what = ("`oracle lam L [beta B]` picks them on the 24 novel views themselves (512², 4 px), greedy and, for "
            "B = 1, refined by up to 30 swaps: a ceiling for any choice from the pool, not a method"
            if oracle else "`greedy lam L [beta B]` picks them on the training views")
    lines = ["# Precision / coverage frontier (preset cpu)" + (": oracle ceiling" if oracle else ""), "",
             "Made by `python -m benchmarks.frontier " + " ".join(argv) + "` (see its docstring). `run` is the "
             "run itself; the other rows choose as many curves from the run's pool (its curves, outlines, "
             "evidence chains, naive contours, chords through its worst-covered surface, mesh contour generators) "
             "maximising line F_B - L * coverage (B = 1 unless shown; B < 1 weighs precision more): " + what + ". "
             "Novel-view metrics as defined in `../shared/notes/metrics.md`; bounds are issue 7's acceptance. "
             "Greedy picks are not optimal: the frontier is what is reachable. The pool is wider than the final "
             "choice's (`stage2.select_*`), which leaves out the contours and candidates that loop, and caps the "
             "mean turning of the set.", "",
             head, "|---|---|---|" + "---|" * len(SHOWN) + "---|---|"]
    for r in rows:
        src = ", ".join(f"{k} {v}" for k, v in r["sources"].items() if v)
        train = ("-" if r["train_precision"] is None else
                 f"{r['train_precision']:.3f} / {r['train_recall']:.3f} / {r['train_coverage']:.4f}")
        lines.append(f"| {r['mesh']} | {r['set']} | {train} | " + " | ".join(f"{r[k]:.4f}" for k in SHOWN)
                     + f" | {src} | {r['meets']} |")
    lines += ["", "Runs:", "", *[f"    {c}" for c in cmds], ""]
    path.with_suffix(".md").write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", nargs="+", default=["spot", "teapot", "bunny", "cow"])
    ap.add_argument("--lams", nargs="+", type=float, default=[0.0, 2.0, 5.0, 10.0, 20.0])
    ap.add_argument("--betas", nargs="+", type=float, default=[1.0])
    ap.add_argument("--out", default="results/quality")
    ap.add_argument("--table", default="benchmarks/results/frontier-cpu")
    ap.add_argument("--oracle", action="store_true",
                    help="choose on the novel views themselves: a ceiling for the pool, not a method")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    rows, cmds = [], []
    for name in a.meshes:
        r, c = frontier(name, a.lams, a.betas, Path(a.out), oracle=a.oracle)
        rows += r
        cmds.append(c)
        write(REPO / a.table, rows, cmds, argv, oracle=a.oracle)
    return 0


if __name__ == "__main__":
    sys.exit(main())
