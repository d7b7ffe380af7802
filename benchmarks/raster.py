"""Speed of the differentiable stroke rasterizer (pipeline.raster), forward + backward.

Run from the repository root::

    .venv/bin/python benchmarks/raster.py            # or: python -m benchmarks.raster
    .venv/bin/python benchmarks/raster.py --curves out/curves.json

40 curves (default: deterministic synthetic cubic Bezier curves in the unit-sphere region, seeded;
with ``--curves``: the curves of a pipeline ``curves.json``) are sampled with
``recommended_samples(res)`` points, projected with ``Camera(elev=15, azim=30, res=R)`` and drawn at
224^2 and 512^2 with ``stroke_width_px(res)``. Timed: forward + backward (``ink.backward`` of a fixed
random upstream gradient), median wall-clock ms, on ``--threads`` torch threads (default 1); the
table also shows the median thread-CPU ms of the fast path (wall minus waiting, telling on a busy
machine). The dense reference computes every pixel x segment pair and is timed over fewer runs.
Prints a table and writes ``benchmarks/results/raster.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch

from pipeline.geometry.cameras import Camera, project
from pipeline.raster import (rasterize_polylines, rasterize_polylines_dense, recommended_samples,
                             stroke_width_px)

RESULTS = Path(__file__).resolve().parent / "results" / "raster.json"


def synthetic_curves(n: int, seed: int = 0) -> torch.Tensor:
    """(n, 4, 3) cubic Bezier control points: chords of 0.25-1.0 (10-40 % of a 512^2 view) starting
    in the unit ball, inner control points bent off the chord by up to 30 % of its length."""
    g = torch.Generator().manual_seed(seed)
    p0 = torch.randn(n, 3, generator=g)
    p0 = p0 / p0.norm(dim=1, keepdim=True) * (0.4 + 0.5 * torch.rand(n, 1, generator=g))
    direc = torch.randn(n, 3, generator=g)
    direc = direc / direc.norm(dim=1, keepdim=True)
    length = 0.25 + 0.75 * torch.rand(n, 1, generator=g)
    p3 = p0 + length * direc
    bend = (torch.rand(n, 2, 3, generator=g) - 0.5) * 0.6 * length.unsqueeze(1)
    p1 = p0 + (p3 - p0) / 3 + bend[:, 0]
    p2 = p0 + 2 * (p3 - p0) / 3 + bend[:, 1]
    return torch.stack([p0, p1, p2, p3], dim=1)


def load_curves(path: Path) -> torch.Tensor:
    data = json.loads(Path(path).read_text())
    return torch.tensor([c["points"] for c in data["curves"]], dtype=torch.float64).reshape(-1, 4, 3)


def sample_bezier(ctrl: torch.Tensor, S: int) -> torch.Tensor:
    """(N, 4, 3) control points -> (N, S, 3) samples at uniform parameters."""
    t = torch.linspace(0, 1, S, dtype=ctrl.dtype).view(1, S, 1)
    s = 1 - t
    return (s ** 3 * ctrl[:, None, 0] + 3 * s * s * t * ctrl[:, None, 1]
            + 3 * s * t * t * ctrl[:, None, 2] + t ** 3 * ctrl[:, None, 3])


def projected(ctrl: torch.Tensor, res: int) -> torch.Tensor:
    S = recommended_samples(res)
    uv, _ = project(sample_bezier(ctrl.double(), S), [Camera(elev=15, azim=30, res=res)])
    return uv.float().contiguous()  # (1, C, S, 2)


def time_fwd_bwd(fn, pts: torch.Tensor, res: int, width: float, grad_out: torch.Tensor,
                 repeats: int, warmup: int) -> tuple[float, float]:
    """Median wall and thread-CPU milliseconds of ``fn`` forward + backward (upstream gradient
    ``grad_out``, as a loss would pass it), new leaf points each time."""
    wall, cpu = [], []
    for i in range(warmup + repeats):
        p = pts.clone().requires_grad_(True)
        t0, c0 = time.perf_counter(), time.thread_time()
        ink = fn(p, res, width)
        ink.backward(grad_out)
        t1, c1 = time.perf_counter(), time.thread_time()
        assert p.grad is not None
        if i >= warmup:
            wall.append((t1 - t0) * 1e3)
            cpu.append((c1 - c0) * 1e3)
    return statistics.median(wall), statistics.median(cpu)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--curves", type=Path, default=None, help="curves.json of the pipeline")
    ap.add_argument("--n-curves", type=int, default=40)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--dense-repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)

    torch.set_num_threads(args.threads)
    ctrl = load_curves(args.curves) if args.curves else synthetic_curves(args.n_curves, args.seed)
    results: dict = {}
    print(f"{'res':>5} {'S':>4} {'width':>7} {'fast ms':>9} {'(cpu)':>7} {'dense ms':>10} {'ratio':>8} "
          f"{'max|diff|':>10}")
    for res in (224, 512):
        pts = projected(ctrl, res)
        width = stroke_width_px(res)
        g = torch.Generator().manual_seed(args.seed + res)
        grad_out = torch.randn(1, 1, res, res, generator=g)
        with torch.no_grad():
            diff = (rasterize_polylines(pts, res, width) - rasterize_polylines_dense(pts, res, width)).abs().max()
        fast, fast_cpu = time_fwd_bwd(rasterize_polylines, pts, res, width, grad_out, args.repeats, warmup=5)
        dense, _ = time_fwd_bwd(rasterize_polylines_dense, pts, res, width, grad_out, args.dense_repeats, warmup=0)
        results[str(res)] = {"ms_median": round(fast, 3), "dense_ms_median": round(dense, 1),
                             "ratio": round(dense / fast, 1)}
        print(f"{res:>5} {pts.shape[2]:>4} {width:>7.3f} {fast:>9.2f} {fast_cpu:>7.2f} {dense:>10.1f} "
              f"{dense / fast:>8.1f} {float(diff):>10.2e}")
    results["n_curves"] = int(ctrl.shape[0])
    results["threads"] = torch.get_num_threads()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {os.path.relpath(args.out)}")
    return results


if __name__ == "__main__":
    main()
