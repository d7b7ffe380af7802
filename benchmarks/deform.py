"""Milliseconds per edit of the curve-handle deformation (``pipeline/apps/deform.py``), on this machine.

Run from the repository root::

    .venv/bin/python benchmarks/deform.py [--mesh ../shared/meshes/nefertiti/nefertiti.obj] [--n-curves 40]

The mesh is read with the pipeline's loader and normalised (no repair: the cost depends on the vertex
count only); the curves are the pipeline's initial curves (furthest-point seeds on the surface and the
authors' random walk, ``init_sigma`` 0.04, run three times longer so they are as long as optimised ones).
Precomputation = the skinning weights (k-d tree, top-k softmax) plus the per-curve blocks of an
interactive session. One *edit update* = one control point of one random curve moved by a random
offset, and the new vertex positions: ``DeformSession.set_curve`` (what an interactive tool calls, only
the vertices with weight on that curve) and ``Skinning.deform`` (all curves, all vertices, what the
``Deform`` task does once). Medians over ``--repeats`` edits after 3 warm-up edits.

Target (issue 10): <= 50 ms per edit update for nefertiti x 40 curves after precomputation.
Writes ``benchmarks/results/deform.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.apps.deform import Skinning  # noqa: E402
from pipeline.apps.settings import DeformConfig  # noqa: E402
from pipeline.geometry.cameras import apply_normalization, normalization  # noqa: E402
from pipeline.geometry.curves import init_curves  # noqa: E402
from pipeline.geometry.sampling import sample_surface  # noqa: E402
from pipeline.mesh.load import load_mesh  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results" / "deform.json"
TARGET_MS = 50.0


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--mesh", type=Path, default=ROOT.parent / "shared" / "meshes" / "nefertiti" / "nefertiti.obj")
    ap.add_argument("--n-curves", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)

    mesh = load_mesh(args.mesh)
    V = apply_normalization(np.asarray(mesh.vertices), *normalization(np.asarray(mesh.vertices)))
    F = np.asarray(mesh.faces)
    curves = init_curves(sample_surface(V, F, n=5000, seed=args.seed), args.n_curves, sigma=0.12,
                         seed=args.seed).double().numpy()
    st = DeformConfig()
    t0 = time.perf_counter()
    skin = Skinning.build(V, curves, st)
    t1 = time.perf_counter()
    session = skin.session()
    t2 = time.perf_counter()
    rng = np.random.default_rng(args.seed)
    edited = curves.copy()
    inc, full, touched = [], [], []
    for i in range(args.repeats + 3):
        c, j = int(rng.integers(len(curves))), int(rng.integers(4))
        edited[c, j] += rng.normal(scale=0.05, size=3)
        a = time.perf_counter()
        session.set_curve(c, edited[c])
        b = time.perf_counter()
        out = skin.deform(edited)
        e = time.perf_counter()
        if i >= 3:
            inc.append((b - a) * 1e3)
            full.append((e - b) * 1e3)
            touched.append(len(session._blocks[c][0]))
    err = float(np.abs(out - session.vertices).max())
    res = {"mesh": args.mesh.name, "vertices": int(len(V)), "faces": int(len(F)), "curves": int(len(curves)),
           "settings": {"tau": st.tau, "top_k": st.top_k, "samples_per_curve": st.samples_per_curve},
           "weights_s": round(t1 - t0, 3), "session_s": round(t2 - t1, 3),
           "edit_ms_session_median": round(statistics.median(inc), 3),
           "edit_ms_full_median": round(statistics.median(full), 3),
           "edit_ms_full_max": round(max(full), 3),
           "vertices_touched_median": int(statistics.median(touched)),
           "session_vs_full_max_abs_diff": err, "target_ms": TARGET_MS,
           "meets_target": bool(statistics.median(full) <= TARGET_MS), "cpu_count": os.cpu_count()}
    print(f"{'mesh':>14} {'vertices':>9} {'curves':>7} {'weights s':>10} {'edit ms (session)':>18} "
          f"{'edit ms (full)':>15} {'target':>7}")
    print(f"{res['mesh']:>14} {res['vertices']:>9} {res['curves']:>7} {res['weights_s']:>10.3f} "
          f"{res['edit_ms_session_median']:>18.3f} {res['edit_ms_full_median']:>15.3f} {TARGET_MS:>7.0f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"wrote {os.path.relpath(args.out)}")
    return res


if __name__ == "__main__":
    main()
