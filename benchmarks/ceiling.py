"""The continuous ceiling: how far line precision and coverage can be traded when a run's curves are moved freely
by gradient on the 24 *novel* views themselves, the evaluation's own views.

    python -m benchmarks.ceiling --meshes spot teapot bunny --lams 0 10 20 30 [--steps 300] [--fold 1]

For each mesh the ``new`` variant of ``benchmarks/quality.py`` is run (cached stages are reused). Starting from its
curves, Adam (``--steps`` steps, learning rate 0.004) minimises

    -soft_precision(novel views, 4 px) + lam * coverage + 300 * adherence + fold * fold_prior

with :func:`pipeline.losses.precision.soft_line_precision` against the distance transforms of the novel views' hidden-line Freestyle renders
(512²; the binding metric's targets and tolerance), the coverage term on 8,000 surface samples, adherence the
squared distance of the curve samples to the nearest of 300,000 surface samples (the curves stay on the surface)
and :func:`pipeline.losses.regularizers.fold_prior` (``--fold 0``: no prior against hooks and loops). Every
result is scored by the binding metrics (``benchmarks.frontier.novel_scores``). No run may see these views, so
this is a ceiling probe, not a method: where it misses a bound, so will any method that sees only the training
views. It is a local optimum from the run's curves, not a proof. Unlike the pool oracle
(``benchmarks/frontier.py --oracle``) the curves are not limited to a pool. Table on stdout and in
``benchmarks/results/ceiling-cpu.md`` (and ``.json``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from benchmarks.frontier import SHOWN, meets, novel_scores
from benchmarks.quality import REPO, ensure_run

#: the line shares whose regions the table reports
REGION_TAUS = (0.5, 0.7)


def lineness(points: np.ndarray, cameras: Sequence, dist: torch.Tensor, tol_px: float) -> np.ndarray:
    """(P,) share of the views in which each of ``points`` (P, 3) projects within ``tol_px`` of a line pixel
    (``dist``: (V, 1, R, R) pixel distance to the nearest line pixel of each of the V ``cameras``' views)."""
    from pipeline.geometry.cameras import project

    uv, _ = project(torch.as_tensor(points, dtype=torch.float64), cameras)
    ij = np.clip(np.rint(uv.numpy()).astype(int), 0, dist.shape[-1] - 1)          # (V, P, 2) column, row
    d = np.stack([dist[v, 0].numpy()[ij[v, :, 1], ij[v, :, 0]] for v in range(len(cameras))])
    return (d <= tol_px).mean(axis=0)


def region_coverage(surface: np.ndarray, share: np.ndarray, taus: Sequence[float]) -> dict[str, float]:
    """For each tau, the area share of the ``surface`` samples (P, 3) whose line ``share`` (P,) is >= tau,
    and the coverage (metrics.md's squared convention) of the whole surface by that region drawn completely:
    a lower bound on the coverage of any curves on the surface that stay inside it."""
    from scipy.spatial import cKDTree

    out = {}
    for tau in taus:
        keep = share >= tau
        d = cKDTree(surface[keep]).query(surface)[0] if keep.any() else np.full(len(surface), np.inf)
        out[f"share_{tau:g}"], out[f"coverage_{tau:g}"] = float(keep.mean()), float(np.mean(d ** 2))
    return out


def ceiling(name: str, lams: list[float], steps: int, fold: float, out_root: Path) -> tuple[list[dict], str]:
    from scipy.spatial import cKDTree

    from pipeline.evaluate.lines import MAIN_TOL_PX
    from pipeline.geometry.curves import evaluate
    from pipeline.geometry.distance import raycasting_scene
    from pipeline.geometry.sampling import sample_surface
    from pipeline.losses.precision import line_distances, soft_line_precision
    from pipeline.losses.regularizers import coverage_term, fold_prior
    from pipeline.optimize.polish import sampled_adherence
    from pipeline.render.targets import load_render_set
    from pipeline.stages.clean import load_clean_mesh

    run, cmd = ensure_run(name, "new", out_root)
    novel = load_render_set(run.stage_folder("render_novel"))
    V, Fc, _ = load_clean_mesh(run.stage_folder("clean"))
    scene = raycasting_scene(V, Fc)
    dist = line_distances(novel.freestyle[:, 0].numpy())
    seed = run.cfg.run.seed
    surface = torch.tensor(np.asarray(sample_surface(V, Fc, n=8000, seed=seed + 1)), dtype=torch.float32)
    dense = np.asarray(sample_surface(V, Fc, n=300_000, seed=seed + 2))
    tree = cKDTree(dense)
    start = run.curves.float()
    area = np.asarray(sample_surface(V, Fc, n=100_000, seed=0))  # the coverage metric's samples
    regions = {"mesh": Path(name).stem,
               **region_coverage(area, lineness(area, novel.cameras, dist, MAIN_TOL_PX), REGION_TAUS)}
    rows = [{"mesh": Path(name).stem, "set": "run", "steps": 0,
             **{k: v for k, v in novel_scores(run, start, V, Fc, novel, scene).items() if k in SHOWN}}]
    for lam in lams:
        t0 = time.perf_counter()
        c = start.clone().requires_grad_(True)
        opt = torch.optim.Adam([c], lr=0.004)
        for _ in range(steps):
            p = evaluate(c, 48).reshape(-1, 3)
            loss = (-soft_line_precision(c, novel.cameras, dist, tol_px=MAIN_TOL_PX, temp_px=0.6)
                    + lam * coverage_term(surface, evaluate(c, 64).reshape(-1, 3))
                    + 300.0 * sampled_adherence(p, dense, tree) + fold * fold_prior(c))
            opt.zero_grad()
            loss.backward()
            opt.step()
        scores = novel_scores(run, c.detach(), V, Fc, novel, scene)
        rows.append({"mesh": Path(name).stem, "set": f"ceiling lam {lam:g}", "steps": steps,
                     **{k: v for k, v in scores.items() if k in SHOWN}})
        print(f"{rows[-1]['mesh']:10s} lam {lam:<5g} " + " ".join(
            f"{k.replace('line_', '')}={rows[-1][k]:.4f}" for k in SHOWN) + f"  {time.perf_counter() - t0:.0f} s",
            flush=True)
    for r in rows:
        r["meets"] = meets(r)
    return rows, regions, cmd


def write(path: Path, rows: list[dict], regions: list[dict], cmds: list[str], argv: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.with_suffix(".json").write_text(json.dumps({"rows": rows, "regions": regions, "commands": cmds, "argv": argv}, indent=1))
    lines = ["# Precision / coverage: the continuous ceiling (preset cpu)", "",
             "Made by `python -m benchmarks.ceiling " + " ".join(argv) + "` (see its docstring). `run` is the run "
             "itself; `ceiling lam L` moves its curves by gradient on the 24 novel views themselves (soft line "
             "precision at 4 px against their hidden-line Freestyle renders, minus L * coverage, kept on the "
             "surface): a ceiling probe, not a method. Metrics as defined in `../shared/notes/metrics.md`; bounds "
             "are issue 7's acceptance.", "",
             "| mesh | set | steps | " + " | ".join(k.replace("line_", "") for k in SHOWN) + " | bounds |",
             "|---|---|---|" + "---|" * len(SHOWN) + "---|"]
    for r in rows:
        lines.append(f"| {r['mesh']} | {r['set']} | {r['steps']} | " + " | ".join(f"{r[k]:.4f}" for k in SHOWN)
                     + f" | {r['meets']} |")
    lines += ["", "Where the lines are: the share of the surface area whose points project within 4 px of a line "
              "in at least tau of the 24 novel views, and the coverage of the whole surface if all of that region "
              "were drawn (a lower bound for curves that stay inside it; the bound is 0.006).", "",
              "| mesh | " + " | ".join(f"area tau {t:g} | coverage tau {t:g}" for t in REGION_TAUS) + " |",
              "|---|" + "---|---|" * len(REGION_TAUS)]
    for g in regions:
        lines.append(f"| {g['mesh']} | " + " | ".join(
            f"{g[f'share_{t:g}']:.3f} | {g[f'coverage_{t:g}']:.4f}" for t in REGION_TAUS) + " |")
    lines += ["", "Runs:", "", *[f"    {c}" for c in cmds], ""]
    path.with_suffix(".md").write_text("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--meshes", nargs="+", default=["spot", "teapot", "bunny"])
    ap.add_argument("--lams", nargs="+", type=float, default=[0.0, 10.0, 20.0, 30.0])
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--fold", type=float, default=1.0, help="weight of the fold prior (0: none)")
    ap.add_argument("--out", default="results/quality")
    ap.add_argument("--table", default="benchmarks/results/ceiling-cpu")
    a = ap.parse_args(argv)
    if a.steps < 1:
        raise SystemExit("wir3d: error: --steps must be >= 1")
    torch.set_num_threads(1)
    rows, regions, cmds = [], [], []
    for name in a.meshes:
        r, g, c = ceiling(name, a.lams, a.steps, a.fold, Path(a.out))
        rows += r
        regions.append(g)
        cmds.append(c)
        write(REPO / a.table, rows, regions, cmds, argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
