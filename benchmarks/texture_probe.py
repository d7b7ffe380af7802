"""The texture frontier of the simplest texture strokes: the default's final curves plus the first k curves fitted to
stable texture evidence, each k scored by the binding metrics on the 24 novel views.

    python -m benchmarks.texture_probe --meshes spot bob [--max 12]

For each mesh the ``new`` variant of ``benchmarks/quality.py`` is run (cached stages are reused; texture strokes
off). Its texture evidence (the evidence stage with ``stage2.texture_strokes = true``: the albedo's texture lines
lifted and scored for stability) gives up to ``--max`` candidates by :func:`pipeline.stages.optimize.texture_curves`
(chains of stable texture evidence the curves do not draw, chosen greedily to cover that evidence); k = 0 .. max of
them are appended, not optimised. The table (stdout, ``benchmarks/results/texture-probe-cpu.md`` and ``.json``)
shows what each texture stroke costs in geometric line F and buys in ``texture_recall`` and ``line_f_all``: the
exchange rate a texture budget works with, measured before any method is tuned to it.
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
    """The run's evidence with texture strokes on (the evidence stage run here if it is not cached)."""
    from pipeline.config import Config
    from pipeline.evidence.stability import read_evidence
    from pipeline.io.atomic import atomic_dir
    from pipeline.io.cache import stage_folder
    from pipeline.stages import STAGES, keys_for
    from pipeline.stages.registry import StageContext, run_stage

    d = run.cfg.to_dict()
    d["stage2"]["texture_strokes"] = True
    cfg = Config.from_dict(d)
    ext = run.externals()
    keys = keys_for(cfg, ext)
    folder = stage_folder(ext["mesh"], "evidence", keys["evidence"])
    if not folder.is_dir():
        st = STAGES["evidence"]
        with atomic_dir(folder) as tmp:
            ctx = StageContext(cfg=cfg, out=tmp, inputs={n: run.stage_folder(n) for n in st.input_names(cfg)},
                               mesh=run.mesh, externals=ext, key=keys["evidence"], threads=1, cores=1)
            run_stage(st, ctx, {n: keys[n] for n in st.input_names(cfg)})
    return read_evidence(folder / "evidence.npz"), cfg


def probe(name: str, k_max: int, out_root: Path) -> tuple[list[dict], str]:
    from pipeline.geometry.distance import raycasting_scene
    from pipeline.render.curves import render_curves
    from pipeline.render.targets import load_metric_texture_lines, load_render_set
    from pipeline.stages.clean import load_clean_mesh
    from pipeline.stages.evaluate import line_metrics, texture_recall_metrics
    from pipeline.stages.optimize import texture_curves
    from pipeline.stages.render import has_appearance

    run, cmd = ensure_run(name, "new", out_root)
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
