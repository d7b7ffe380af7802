"""The texture frontier of the simplest texture strokes: the default's final curves plus the first k curves fitted to
stable texture evidence, each k scored by the binding metrics on the 24 novel views.

    python -m benchmarks.texture_probe --meshes spot bob [--max 12]

For each mesh the ``texture_off`` variant of ``benchmarks/quality.py`` is run (cached stages are reused). Its
texture evidence (:func:`pipeline.stages.texture.texture_evidence`: the albedo's texture lines lifted and scored
for stability) gives up to ``--max`` candidates by :func:`pipeline.stages.texture.texture_curves`
(chains of stable texture evidence the curves do not draw, chosen greedily to cover that evidence); k = 0 .. max of
them are appended, not optimised. The table (stdout, ``benchmarks/results/texture-probe-cpu.md`` and ``.json``)
shows what each texture stroke costs in geometric line F and buys in ``texture_recall`` and ``line_f_all``: the
exchange rate a texture budget works with, measured before any method is tuned to it (session 14, when the
candidates were no shorter than the length prior's ``min_length``; the texture stage now chooses among them by
that exchange rate, :mod:`pipeline.optimize.texture`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from benchmarks.quality import REPO, ensure_run

SHOWN = ("line_f", "line_precision", "line_recall", "line_f_all", "texture_recall", "loop_rate", "turning")


def texture_evidence(run) -> dict:
    """The run's texture evidence as the texture strokes lift it (the albedo's texture lines of the training views)."""
    from pipeline.render.targets import load_render_set, render_texture_lines
    from pipeline.stages.texture import texture_evidence as lift

    renders = load_render_set(run.stage_folder("render_train"))
    return lift(renders, render_texture_lines(renders, run.cfg.render), run.cfg), run.cfg


def probe(name: str, k_max: int, out_root: Path) -> tuple[list[dict], str]:
    from pipeline.geometry.distance import raycasting_scene
    from pipeline.render.curves import render_curves
    from pipeline.render.targets import load_metric_texture_lines, load_render_set
    from pipeline.stages.clean import load_clean_mesh
    from pipeline.stages.evaluate import line_metrics, texture_recall_metrics
    from pipeline.stages.texture import texture_curves
    from pipeline.stages.render import has_appearance

    run, cmd = ensure_run(name, "texture_off", out_root)
    ev, cfg = texture_evidence(run)
    curves = run.curves.float()
    cand = texture_curves(ev, k_max, cfg.stage2, cfg.run.seed, curves)
    clean, novel_dir = run.stage_folder("clean"), run.stage_folder("render_novel")
    V, F, _ = load_clean_mesh(clean)
    scene = raycasting_scene(V, F)
    novel, tex = load_render_set(novel_dir), load_metric_texture_lines(novel_dir)
    rows = []
    for k in range(len(cand) + 1):
        c = torch.cat([curves, cand[:k].float()])
        ink = render_curves(c, novel.cameras, width_at_512=run.cfg.render.line_width_at_512)
        m = line_metrics(run.cfg, scene, c, novel, ink, has_appearance(clean), tex)
        m.update(texture_recall_metrics(clean, c))
        rows.append({"mesh": Path(name).stem, "k": k, **{x: m.get(x) for x in SHOWN}})
        print(" ".join(f"{x}={v:.4f}" if isinstance(v, float) else f"{x}={v}" for x, v in rows[-1].items()), flush=True)
    return rows, cmd


def write(path: Path, rows: list[dict], cmds: list[str], argv: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.with_suffix(".json").write_text(json.dumps({"rows": rows, "commands": cmds}, indent=1))
    lines = ["# Texture frontier: the default plus k texture-evidence curves (novel views)", "",
             f"Made by `python -m benchmarks.texture_probe {' '.join(argv)}` (the module docstring says how).", "",
             "| mesh | k | " + " | ".join(s.replace("line_", "") for s in SHOWN) + " |",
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
    ap.add_argument("--max", type=int, default=12, dest="k_max")
    ap.add_argument("--out", default="results/quality")
    ap.add_argument("--table", default="benchmarks/results/texture-probe-cpu")
    a = ap.parse_args(argv)
    rows, cmds = [], []
    for name in a.meshes:
        r, cmd = probe(name, a.k_max, Path(a.out))
        rows += r
        cmds.append(cmd)
        write(REPO / a.table, rows, cmds, argv)
    return 0


if __name__ == "__main__":
    sys.exit(main())
