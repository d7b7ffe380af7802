"""``curves.obj`` and ``curves.ply``: every curve sampled as a polyline, in original mesh coordinates.

OBJ: ``v`` lines, then one ``l i j k ...`` element per curve (an ``o curve_NNN`` group before it, the
stage in a comment). PLY (ASCII): the vertices with a ``curve`` index, and ``edge`` elements
(``vertex1 vertex2``) joining consecutive samples of a curve. Any tool that reads line elements
(Blender, MeshLab, trimesh) opens them.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from ..checks import check_shape
from ..geometry.curves import evaluate
from ..geometry.frame import Frame
from ..io.atomic import atomic_write_text
from .curves_json import stage_label
from .context import ExportContext

__all__ = ["SAMPLES", "sample_polylines", "write_obj", "write_ply"]

#: samples per curve of the exported polylines
SAMPLES = 64


def sample_polylines(curves: torch.Tensor, frame: Frame, samples: int = SAMPLES) -> np.ndarray:
    """(N, 4, 3) normalised curves -> (N, samples, 3) float64 points in original coordinates."""
    check_shape(curves, ["N", "4", "3"], "curves")
    pts = evaluate(curves.detach().double(), int(samples)).numpy()
    return frame.to_original(pts)


def write_obj(curves: torch.Tensor, stages: Sequence[int], frame: Frame, out_dir: Path,
              context: ExportContext | None = None) -> Path:
    """Write ``curves.obj`` (polylines, ``l`` elements) into ``out_dir``."""
    pts = sample_polylines(curves, frame)
    n, s = pts.shape[:2]
    buf = io.StringIO()
    buf.write(f"# WIR3D curves: {n} cubic Beziers sampled at {s} points, original mesh coordinates\n")
    np.savetxt(buf, pts.reshape(-1, 3), fmt="v %.9g %.9g %.9g")
    for i in range(n):
        idx = " ".join(str(i * s + j + 1) for j in range(s))
        buf.write(f"o curve_{i:03d}\n# stage {stage_label(stages[i])}\nl {idx}\n")
    path = Path(out_dir) / "curves.obj"
    atomic_write_text(path, buf.getvalue())
    return path


def write_ply(curves: torch.Tensor, stages: Sequence[int], frame: Frame, out_dir: Path,
              context: ExportContext | None = None) -> Path:
    """Write ``curves.ply`` (ASCII: vertices with their curve index, edges between samples)."""
    pts = sample_polylines(curves, frame)
    n, s = pts.shape[:2]
    curve_of = np.repeat(np.arange(n), s)
    edges = np.array([(i * s + j, i * s + j + 1) for i in range(n) for j in range(s - 1)], dtype=np.int64)
    buf = io.StringIO()
    buf.write("ply\nformat ascii 1.0\n"
              f"comment WIR3D curves: {n} cubic Beziers sampled at {s} points, original mesh coordinates\n"
              f"element vertex {n * s}\nproperty double x\nproperty double y\nproperty double z\n"
              "property int curve\n"
              f"element edge {len(edges)}\nproperty int vertex1\nproperty int vertex2\nend_header\n")
    if n:
        rows = np.column_stack([pts.reshape(-1, 3), curve_of])
        np.savetxt(buf, rows, fmt="%.9g %.9g %.9g %d")
        np.savetxt(buf, edges, fmt="%d %d")
    path = Path(out_dir) / "curves.ply"
    atomic_write_text(path, buf.getvalue())
    return path
