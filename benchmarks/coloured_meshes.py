"""Held-out textured meshes: untextured shared meshes given per-vertex colours (PLY ``red green blue``), the
appearance kind none of the seven textured meshes has, with three kinds of pattern nobody tuned on.

    python -m benchmarks.coloured_meshes [--out results/coloured]

Writes ``bunny_spots.ply`` (18 dark spots on cream: discs of 7 % of the diagonal around surface samples),
``teapot_stripes.ply`` (nine red and white bands by height) and ``armadillo_regions.ply`` (six colour regions:
the Voronoi cells of six vertices). Seeded; the texture strokes are measured on them by
``python -m benchmarks.quality --meshes results/coloured/*.ply --variants texture_off new --no-gallery
--table benchmarks/results/texture-heldout-cpu``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from benchmarks.quality import mesh_path

CREAM, BROWN = (0.95, 0.9, 0.75), (0.35, 0.2, 0.1)
RED, WHITE = (0.8, 0.1, 0.1), (0.97, 0.97, 0.97)
PALETTE = np.array([[0.9, 0.6, 0.2], [0.2, 0.4, 0.8], [0.9, 0.9, 0.85], [0.3, 0.6, 0.3], [0.6, 0.2, 0.5],
                    [0.95, 0.85, 0.3]])


def _nearest(V: np.ndarray, seeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) distance to and index of the nearest of ``seeds`` (S, 3) for each vertex of ``V`` (N, 3)."""
    from scipy.spatial import cKDTree

    return cKDTree(seeds).query(V)


def colours(name: str, mesh, seed: int) -> np.ndarray:
    """(N, 3) vertex colours in [0, 1] of the pattern ``name`` (``spots``, ``stripes``, ``regions``) on ``mesh``."""
    V = np.asarray(mesh.vertices)
    if name == "spots":
        seeds = mesh.sample(18, seed=seed)
        d, _ = _nearest(V, seeds)
        return np.where((d < 0.07 * np.linalg.norm(np.ptp(V, axis=0)))[:, None], BROWN, CREAM)
    if name == "stripes":
        h = (V[:, 1] - V[:, 1].min()) / np.ptp(V[:, 1])
        return np.where((np.floor(h * 9) % 2 == 0)[:, None], RED, WHITE)
    if name == "regions":
        _, cell = _nearest(V, V[np.random.default_rng(seed).choice(len(V), len(PALETTE), replace=False)])
        return PALETTE[cell]
    raise ValueError(f"unknown pattern {name!r}")


def main(argv: list[str] | None = None) -> int:
    import trimesh

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/coloured")
    a = ap.parse_args(sys.argv[1:] if argv is None else argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for mesh_name, pattern, seed in (("bunny", "spots", 3), ("teapot", "stripes", 0), ("armadillo", "regions", 16)):
        m = trimesh.load(mesh_path(mesh_name), force="mesh", process=True)
        rgb = (np.clip(colours(pattern, m, seed), 0.0, 1.0) * 255).astype(np.uint8)
        m.visual = trimesh.visual.ColorVisuals(m, vertex_colors=rgb)
        path = out / f"{mesh_name}_{pattern}.ply"
        m.export(path)
        print(path, len(m.vertices), "vertices", len(m.faces), "faces")
    return 0


if __name__ == "__main__":
    sys.exit(main())
