"""Many-part probe: do a run's strokes jump between the parts of a mesh, or cross the empty space between them?

    python -m benchmarks.parts RESULT [RESULT ...] [--gap 0.02] [--json out.json]

For every curve of each curve stage of a result (stage I, stage II, the final choice, the polish, the final curves)
and for every candidate of the final choice's pool (lifted outlines, stable-evidence chains, mesh contour pieces)
and of the stage starts' sources, 64 samples are projected onto the cleaned mesh (open3d closest points):

* ``gap``: the largest distance of a sample to the surface (normalised frame); a stroke whose gap is above
  ``--gap`` (0.02: 1 % of the shape's size, about 2 px of a training view) runs through empty space;
* ``jumps``: how often the part under the samples (the connected piece of the nearest face, vertices welded by
  position) changes along the curve, counting only runs of at least 4 samples (a curve along a seam between two
  touching parts flickers between them); a stroke with a jump draws two parts as one line.

Printed per source: curves, share with a gap, share with a jump, mean jumps, and the mean turning; ``--json``
keeps the per-curve numbers.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

RUN = 4  # samples a part must hold in a row to count


def part_labels(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(F,) connected piece of every face, vertices welded by position."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    _, inv = np.unique(V, axis=0, return_inverse=True)
    Fw = inv.reshape(-1)[F]
    n = int(Fw.max()) + 1
    g = coo_matrix((np.ones(2 * len(Fw)), (np.repeat(Fw[:, 0], 2), Fw[:, 1:].ravel())), shape=(n, n))
    return connected_components(g, directed=False)[1][Fw[:, 0]]


def probe(curves: torch.Tensor, scene, labels: np.ndarray, gap: float, n: int = 64) -> dict:
    """Per-curve ``gap`` and ``jumps`` of (N, 4, 3) curves against the raycasting ``scene`` of a mesh with face
    ``labels``."""
    import open3d as o3d

    from pipeline.geometry.curves import evaluate

    if len(curves) == 0:
        return {"gap": [], "jumps": []}
    pts = evaluate(curves.double(), n).numpy().reshape(-1, 3).astype(np.float32)
    q = scene.compute_closest_points(o3d.core.Tensor(pts))
    d = np.linalg.norm(q["points"].numpy() - pts, axis=1).reshape(len(curves), n)
    lab = labels[q["primitive_ids"].numpy()].reshape(len(curves), n)
    jumps = []
    for row in lab:
        runs, start = [], 0
        for i in range(1, n + 1):
            if i == n or row[i] != row[start]:
                if i - start >= RUN:
                    runs.append(row[start])
                start = i
        jumps.append(int(sum(a != b for a, b in zip(runs, runs[1:]))))
    return {"gap": d.max(1).round(4).tolist(), "jumps": jumps}


def summary(name: str, rec: dict, gap: float) -> str:
    g, j = np.asarray(rec["gap"]), np.asarray(rec["jumps"])
    if len(g) == 0:
        return f"| {name} | 0 | | | |"
    return (f"| {name} | {len(g)} | {(g > gap).mean():.2f} | {(j > 0).mean():.2f} | {j.mean():.2f} | "
            f"{np.median(g):.4f} |")


def run(result: Path, gap: float) -> dict:
    from pipeline.apps.result import open_result
    from pipeline.geometry.distance import raycasting_scene
    from pipeline.stages.clean import load_clean_mesh
    from pipeline.stages.optimize import read_stage_output

    res = open_result(result)
    V, F, _ = load_clean_mesh(res.stage_folder("clean"))
    scene, labels = raycasting_scene(V, F), part_labels(V, F)
    out: dict = {"result": str(result), "parts": int(labels.max() + 1)}
    for stage in ("stage1", "stage2", "select", "polish"):
        folder = res.stage_folder(stage)
        if not folder.is_dir():  # keyed with the encoder actually used: the newest folder of the stage instead
            found = sorted(folder.parent.glob(f"{stage}-*[!t]"), key=lambda f: f.stat().st_mtime)
            folder = found[-1] if found else folder
        if (folder / "curves.json").is_file():
            out[stage] = probe(read_stage_output(folder)[0], scene, labels, gap)
    out["final"] = probe(res.curves, scene, labels, gap)
    try:
        pool = np.load(res.stage_folder("pool") / "pool.npz")
        for src in ("outline", "evidence", "mesh"):
            if src in pool.files:
                out[f"pool {src}"] = probe(torch.from_numpy(pool[src]), scene, labels, gap)
    except Exception:
        pass
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+")
    ap.add_argument("--gap", type=float, default=0.02)
    ap.add_argument("--json", default="")
    a = ap.parse_args(argv)
    rows = []
    for r in a.results:
        rec = run(Path(r), a.gap)
        rows.append(rec)
        print(f"\n{r} ({rec['parts']} parts)\n\n| curves | n | share with a gap | share with a jump | mean jumps | median gap |"
              "\n|---|---|---|---|---|---|")
        for k, v in rec.items():
            if isinstance(v, dict):
                print(summary(k, v, a.gap))
    if a.json:
        Path(a.json).write_text(json.dumps(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
