"""``curves.blend``: a Blender 5 file of the result, made with bpy in its own process.

One Bézier curve object per curve (bevelled into a tube; one material per stage (texture strokes their own): stage I, stage II,
refine), the cleaned mesh (a scan's work copy above ``mesh.work_faces``) with its UVs and packed texture, a camera and a turntable animation (the
camera orbits once around the up axis over the run's ``eval.turntable_views`` frames at
``eval.turntable_elev``), all in original mesh coordinates under an empty that turns the file's up axis
(y, or ``mesh.up``) into Blender's z-up. The scene is described in :mod:`pipeline.export.blend_worker`,
which runs after ``import bpy`` in a subprocess (the parent never imports bpy: it must come before pymeshlab in a process).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from ..checks import check_shape
from ..errors import warn
from ..geometry.frame import Frame
from ..io.atomic import atomic_write_bytes
from .context import (STAGE_COLORS, STAGE_NAMES, TEXTURE_COLOR, TEXTURE_GROUP, TEXTURE_NAME, ExportContext,
                      display_groups, to_original)

__all__ = ["BEVEL", "run_blend_worker", "blend_job", "write_blend", "read_blend", "control_points"]

WORKER = Path(__file__).with_name("blend_worker.py")
#: tube radius of the curves, normalised units (a 2-3 px wide tube in a 256^2 turntable frame)
BEVEL = 0.01
_BOOTSTRAP = ("import bpy, runpy, sys; sys.argv = sys.argv[1:]; "
              "runpy.run_path(sys.argv[0], run_name='__main__')")


def run_blend_worker(job: dict, timeout_s: float = 600.0) -> dict:
    """Run one job of :mod:`pipeline.export.blend_worker` in a fresh Python process; returns its result.

    Raises:
        RuntimeError: the worker failed or timed out (with the end of its output).
    """
    with tempfile.TemporaryDirectory(prefix="wir3d_blend_") as tmp:
        job_path = Path(tmp) / "job.json"
        job_path.write_text(json.dumps(job))
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        try:
            r = subprocess.run([sys.executable, "-c", _BOOTSTRAP, str(WORKER), str(job_path)], env=env,
                               capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"Blender worker timed out after {timeout_s:.0f} s") from None
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("WIR3D_RESULT ")]
    if r.returncode != 0 or not lines:
        tail = "\n".join((r.stdout + r.stderr).splitlines()[-30:])
        raise RuntimeError(f"Blender worker failed (exit code {r.returncode}):\n{tail}")
    return json.loads(lines[-1][len("WIR3D_RESULT "):])


def blend_job(curves: torch.Tensor, stages: Sequence[int], frame: Frame, out_path: Path,
              context: ExportContext | None = None, render: dict | None = None) -> dict:
    """The worker's ``write`` job for ``curves`` (N, 4, 3) in the normalised frame."""
    check_shape(curves, ["N", "4", "3"], "curves")
    cfg = context.config if context is not None else None
    clean = context.folder("clean") if context is not None else None
    mesh = None
    if clean is not None and (clean / "mesh.npz").is_file():
        from ..stages.clean import work_mesh_file

        tex = clean / "texture.png"
        # a scan's work copy (above mesh.work_faces), not its millions of faces: a reference a .blend opens quickly
        mesh = {"npz": str(work_mesh_file(clean)), **frame.as_dict(), "texture": str(tex) if tex.is_file() else None}
    elif context is not None:
        warn("curves.blend: the cleaned mesh is not in the cache; the file holds the curves only")
    views = cfg.views if cfg else None
    ev = cfg.eval if cfg else None
    job = {
        "mode": "write", "out": str(out_path),
        "curves": to_original(curves, frame).tolist(), "stages": display_groups(stages, context),
        "stage_names": {**{str(k): v for k, v in STAGE_NAMES.items()}, TEXTURE_GROUP: TEXTURE_NAME},
        "colors": {**{str(k): v for k, v in STAGE_COLORS.items()}, TEXTURE_GROUP: TEXTURE_COLOR},
        "bevel": BEVEL * frame.scale, "mesh": mesh,
        "camera": {"target": to_original(np.zeros(3), frame).tolist(),
                   "distance": (views.radius if views else 2.2) * frame.scale,
                   "elev": ev.turntable_elev if ev else 15.0, "fov_deg": views.fov_deg if views else 60.0,
                   "frames": ev.turntable_views if ev else 36, "res": max(ev.turntable_res if ev else 256, 512)},
        "render": render,
    }
    if frame.rotation is not None:  # the file's axes -> y-up: the root and the turntable pivot turn with it
        job["rotation"] = frame.as_dict()["rotation"]
    return job


def write_blend(curves: torch.Tensor, stages: Sequence[int], frame: Frame, out_dir: Path,
                context: ExportContext | None = None, render: dict | None = None) -> Path:
    """The exporter: ``curves.blend`` in ``out_dir`` (written to a temporary file, then renamed)."""
    path = Path(out_dir) / "curves.blend"
    with tempfile.TemporaryDirectory(prefix="wir3d_blend_out_") as tmp:
        tmp_blend = Path(tmp) / "curves.blend"
        run_blend_worker(blend_job(curves, stages, frame, tmp_blend, context, render))
        atomic_write_bytes(path, tmp_blend.read_bytes())
    return path


def read_blend(path: str | Path, render: dict | None = None) -> dict:
    """What a ``curves.blend`` holds, read back with bpy: curve objects in name order (control points
    P0..P3 in the objects' local = original coordinates, material, bevel), meshes, camera positions,
    frame range; with ``render`` (``{"png", "frame", "res", "samples"}``) also a Cycles render."""
    return run_blend_worker({"mode": "read", "blend": str(Path(path).resolve()), "render": render})


def control_points(doc: dict) -> np.ndarray:
    """(N, 4, 3) control points of a :func:`read_blend` result."""
    return np.asarray([c["points"] for c in doc["curves"]], dtype=np.float64).reshape(-1, 4, 3)
