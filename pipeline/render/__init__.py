"""Blender renders of a normalised mesh: Freestyle line drawings, lit surfaces and depth maps.

The parent process never imports ``bpy``: :func:`render_views` writes a job file and starts one
worker subprocess (:mod:`pipeline.render.blender_worker`) that renders every view of the job in one
Blender scene (Cycles on the CPU, or on the GPU: ``RenderSettings.device``), moving the camera between
views. This module stays light to import (no torch, no bpy) because ``python -m
pipeline.render.blender_worker`` imports it too.

Output folder layout (``out_dir``)::

    freestyle/0000.png ...   8-bit grayscale, black lines on pure white (255)
    surface/0000.png ...     RGB, textured or grey, lit, white background, no lines
    depth/0000.npy ...       float32 (res, res) planar depth along the view axis, inf = no surface
    freestyle_visible/0000.png ...  (only when asked for) like freestyle/, hidden lines always off
    albedo/0000.png ...      (only when asked for) RGB, the unlit base colour, white background
    cameras.json             cameras, settings, kinds, Blender version
    contact_sheet.png        a few views, Freestyle | surface side by side
    render.log               the worker's stdout / stderr
"""

from __future__ import annotations

import dataclasses
import json
import os
import queue
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:  # keep the import light: pipeline.cameras pulls in torch
    from pipeline.cameras import Camera

__all__ = ["RenderSettings", "render_views", "KINDS", "ALL_KINDS", "EDGE_TYPES", "make_contact_sheet"]

# The default kinds of a job (render_views' default).
KINDS = ("freestyle", "surface", "depth")
# Every kind a job may ask for: the defaults plus "freestyle_visible", the same Freestyle lines
# (edge types, width, samples) with hidden lines off whatever RenderSettings.hidden_lines says, so one
# job writes both the hidden-line targets and the visible-only lines (3D line evidence).
# "albedo": the unlit base colour (texture x per-vertex colours, or grey) on white, one ray per pixel centre.
# "freestyle_cut": the same strokes of the mesh npz's ``cut_edges`` alone (Freestyle edge marks), hidden or not.
ALL_KINDS = KINDS + ("freestyle_visible", "albedo", "freestyle_cut")
# Freestyle edge types (RenderSettings.edge_types); each maps to the lineset flag ``select_<name>``.
EDGE_TYPES = ("silhouette", "border", "crease", "contour", "external_contour", "suggestive_contour",
              "ridge_valley", "material_boundary", "edge_mark")
REPO_ROOT = Path(__file__).resolve().parents[2]
# Bootstrap for the worker: bpy is imported before anything else in the process (including the
# package __init__ files that `python -m` would import first), so no other library can load a
# clashing embree first (notes/environment.md section 5).
_BOOTSTRAP = ("import bpy, runpy, sys; sys.argv = ['blender_worker'] + sys.argv[1:]; "
              "runpy.run_module('pipeline.render.blender_worker', run_name='__main__', alter_sys=True)")
_LOG_TAIL_LINES = 40


@dataclass
class RenderSettings:
    """Render parameters of one job (saved in ``cameras.json``).

    Attributes:
        res: image side in pixels (overrides the cameras' ``res``).
        line_width_px: Freestyle stroke thickness in pixels.
        hidden_lines: draw contours through the surface (the paper's choice); False = visible only.
            Applies to the ``freestyle`` kind; ``freestyle_visible`` is always visible only.
        crease_angle_deg: Freestyle crease angle (edges whose faces meet at a smaller angle are creases).
        freestyle_samples: Cycles samples of a line view (16 gives anti-aliased strokes).
        surface_samples: Cycles samples of a surface view.
        edge_types: Freestyle edge types, any of :data:`EDGE_TYPES`.
        min_line_px: Freestyle chains shorter than this (pixels, 2D) are not drawn (0: every chain).
        grey: base colour of an untextured surface.
        device: ``cpu``, ``cuda`` or ``auto``: Cycles on the GPU (OptiX, else CUDA) where Blender finds one
            (``auto`` only tries on a machine with an NVIDIA device node); the result names the backend.
    """

    res: int = 224
    line_width_px: float = 1.3
    hidden_lines: bool = True
    crease_angle_deg: float = 134.43
    freestyle_samples: int = 16
    surface_samples: int = 16
    edge_types: tuple[str, ...] = ("silhouette", "border", "crease", "contour")
    min_line_px: float = 0.0
    grey: float = 0.7
    device: str = "cpu"

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["edge_types"] = list(self.edge_types)
        return d


def _check_inputs(mesh_npz: Path, cameras: list, settings: RenderSettings, texture: Path | None,
                  kinds: tuple[str, ...]) -> None:
    import numpy as np

    if not mesh_npz.is_file():
        raise FileNotFoundError(f"mesh npz not found: {mesh_npz}")
    if len(cameras) == 0:
        raise ValueError("need at least one camera")
    bad = [k for k in kinds if k not in ALL_KINDS]
    if bad or len(kinds) == 0 or len(set(kinds)) != len(kinds):
        raise ValueError(f"kinds must be distinct names from {ALL_KINDS}, got {kinds}")
    if int(settings.res) < 8:
        raise ValueError(f"res must be >= 8, got {settings.res}")
    unknown = sorted(set(settings.edge_types) - set(EDGE_TYPES))
    if unknown or len(settings.edge_types) == 0:
        raise ValueError(f"edge_types must be a non-empty subset of {EDGE_TYPES}, got {settings.edge_types}")
    if int(settings.freestyle_samples) < 1 or int(settings.surface_samples) < 1:
        raise ValueError("freestyle_samples and surface_samples must be >= 1")
    if settings.device not in ("cpu", "cuda", "auto"):
        raise ValueError(f"device must be cpu, cuda or auto, got {settings.device!r}")
    if not settings.min_line_px >= 0:
        raise ValueError(f"min_line_px must be >= 0, got {settings.min_line_px}")
    if not settings.line_width_px > 0:
        raise ValueError(f"line_width_px must be > 0, got {settings.line_width_px}")
    with np.load(mesh_npz) as data:
        missing = {"vertices", "faces"} - set(data.files)
        if missing:
            raise ValueError(f"{mesh_npz} lacks arrays {sorted(missing)}")
        if texture is not None and "uv" not in data.files:
            raise ValueError(f"a texture was given but {mesh_npz} has no 'uv' array")
    if texture is not None and not texture.is_file():
        raise FileNotFoundError(f"texture not found: {texture}")


def _tail(path: Path, n: int = _LOG_TAIL_LINES) -> str:
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return "(no log)"
    return "\n".join(lines[-n:])


def render_views(mesh_npz: str | Path, cameras: list[Camera], out_dir: str | Path, *,
                 settings: RenderSettings, texture: str | Path | None = None,
                 kinds: tuple[str, ...] = KINDS, threads: int = 0, timeout_s: float | None = None,
                 progress: Callable[[int, int], None] | None = None) -> dict:
    """Render every camera of a job with Blender in one worker subprocess.

    Args:
        mesh_npz: ``.npz`` with ``vertices`` (V, 3) in the normalised y-up frame, ``faces`` (F, 3)
            and optionally per-vertex ``uv`` (V, 2) and ``colors`` (V, 3) in [0, 1] (sRGB-encoded,
            multiplied into the base colour). Coincident vertices (split at UV or colour seams) are welded
            in Blender, the UVs and colours kept per face corner.
        cameras: views (:class:`pipeline.cameras.Camera`); rendered at ``settings.res``.
        out_dir: output folder (created); see the module docstring for its layout.
        settings: render parameters.
        texture: PNG/JPEG texture for the surface views (needs ``uv`` in the npz), or None for grey.
        kinds: which of ``freestyle``, ``surface``, ``depth`` (the default), ``freestyle_visible`` and
            ``albedo`` (see :data:`ALL_KINDS`) to render, in this order.
        threads: Cycles threads (0 = all cores).
        timeout_s: kill the worker after this many seconds (None = no limit).
        progress: called as ``progress(done, total)`` after each written image, with
            ``total = len(cameras) * len(kinds)``.

    Returns:
        ``{"views", "kinds", "images", "seconds": {kind: wall s}, "cpu_seconds": {kind: CPU s of
        the worker}, "per_view_s": {kind: [wall s, ...]}, "setup_s", "worker_s", "total_s",
        "blender", "vertices", "faces"}`` (``vertices`` / ``faces`` after welding).

    Raises:
        RuntimeError: the worker failed or timed out (the message holds the end of ``render.log``).
    """
    t_start = time.time()
    mesh_npz = Path(mesh_npz).resolve()
    texture = None if texture is None else Path(texture).resolve()
    out_dir = Path(out_dir).resolve()
    kinds = tuple(kinds)
    _check_inputs(mesh_npz, cameras, settings, texture, kinds)
    out_dir.mkdir(parents=True, exist_ok=True)
    cams = [c.with_res(settings.res) for c in cameras]
    if settings.device == "auto" and not any(Path("/dev").glob("nvidia[0-9]*")):
        settings = dataclasses.replace(settings, device="cpu")  # no GPU here: no probe, the CPU render as ever

    job = {
        "mesh_npz": str(mesh_npz),
        "texture": None if texture is None else str(texture),
        "out_dir": str(out_dir),
        "cameras": [{"cam_to_world": c.cam_to_world().tolist(), "fov_deg": float(c.fov_deg)} for c in cams],
        "settings": settings.to_dict(),
        "kinds": list(kinds),
        "threads": int(threads),
    }
    log_path = out_dir / "render.log"
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO_ROOT)] + [p for p in [env.get("PYTHONPATH")] if p])
    env["PYTHONUNBUFFERED"] = "1"
    with tempfile.TemporaryDirectory(prefix="wir3d_render_") as tmp:
        job_path = Path(tmp) / "job.json"
        job_path.write_text(json.dumps(job))
        cmd = [sys.executable, "-c", _BOOTSTRAP, str(job_path)]
        deadline = None if timeout_s is None else t_start + float(timeout_s)
        rc, result, timed_out = _run_worker(cmd, env, log_path, deadline, progress)
    if timed_out:
        raise RuntimeError(f"Blender worker timed out after {timeout_s} s; end of {log_path}:\n{_tail(log_path)}")
    if rc != 0 or result is None:
        raise RuntimeError(f"Blender worker failed (exit code {rc}); end of {log_path}:\n{_tail(log_path)}")
    if settings.device == "cuda" and result.get("cycles_device", "CPU") == "CPU":
        from ..errors import warn

        warn("render.device = cuda but Blender found no GPU (OptiX or CUDA): rendered on the CPU")

    (out_dir / "cameras.json").write_text(json.dumps({
        "cameras": [c.to_dict() for c in cams],
        "settings": settings.to_dict(),
        "kinds": list(kinds),
        "blender": result["blender"],
    }, indent=1))
    if "freestyle" in kinds or "surface" in kinds:
        make_contact_sheet(out_dir, len(cams), out_dir / "contact_sheet.png")
    result.update({"views": len(cams), "kinds": list(kinds), "images": len(cams) * len(kinds),
                   "worker_s": result.pop("total_s"), "total_s": time.time() - t_start})
    return result


def _run_worker(cmd: list[str], env: dict, log_path: Path, deadline: float | None,
                progress: Callable[[int, int], None] | None) -> tuple[int, dict | None, bool]:
    """Run the worker, copy its output into ``log_path``, parse the protocol lines.

    Returns ``(exit code, result dict or None, timed_out)``. The worker is killed on timeout and on
    any exception here (a raising ``progress`` callback, KeyboardInterrupt), never left behind.
    """
    result: dict | None = None
    timed_out = eof = False
    with open(log_path, "w") as log:
        log.write(f"# {cmd[0]} -c <bootstrap: import bpy; run pipeline.render.blender_worker> {cmd[-1]}\n")
        log.flush()
        proc = subprocess.Popen(cmd, cwd=str(REPO_ROOT), env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True,
                                errors="replace", bufsize=1)
        lines: queue.Queue = queue.Queue()

        def pump() -> None:
            assert proc.stdout is not None
            for line in proc.stdout:
                lines.put(line)
            lines.put(None)

        reader = threading.Thread(target=pump, daemon=True)
        reader.start()
        try:
            while True:
                wait = 0.5 if deadline is None else max(0.0, min(0.5, deadline - time.time()))
                try:
                    line = lines.get(timeout=wait)
                except queue.Empty:
                    if deadline is not None and time.time() >= deadline:
                        timed_out = True
                        break
                    continue
                if line is None:
                    eof = True
                    break
                log.write(line)
                if line.startswith("WIR3D_PROGRESS "):
                    if progress is not None:
                        done, total = map(int, line.split()[1:3])
                        progress(done, total)
                elif line.startswith("WIR3D_RESULT "):
                    result = json.loads(line[len("WIR3D_RESULT "):])
        finally:
            if not eof:  # timed out, or an exception here: do not leave the worker running
                proc.kill()
            rc = proc.wait()
            reader.join(timeout=5)
            while not lines.empty():  # whatever the worker wrote before it ended
                line = lines.get()
                if line is not None:
                    log.write(line)
    return rc, result, timed_out


def make_contact_sheet(out_dir: str | Path, n_views: int, path: str | Path, max_views: int = 8,
                       per_row: int = 4) -> None:
    """A grid of up to ``max_views`` evenly spaced views: Freestyle | surface side by side."""
    import numpy as np
    from PIL import Image

    out_dir = Path(out_dir)
    idx = sorted(set(np.linspace(0, n_views - 1, min(max_views, n_views)).round().astype(int).tolist()))
    cells = []
    for i in idx:
        parts = [Image.open(p).convert("RGB") for p in (out_dir / "freestyle" / f"{i:04d}.png",
                                                         out_dir / "surface" / f"{i:04d}.png") if p.is_file()]
        if parts:
            cells.append(parts)
    if not cells:
        return
    w, h = cells[0][0].size
    gap = max(2, w // 56)
    cell_w = len(cells[0]) * w + (len(cells[0]) - 1) * 1
    cols = min(per_row, len(cells))
    rows = (len(cells) + cols - 1) // cols
    sheet = Image.new("RGB", (cols * cell_w + (cols + 1) * gap, rows * h + (rows + 1) * gap), (160, 160, 160))
    for k, parts in enumerate(cells):
        r, c = divmod(k, cols)
        x, y = gap + c * (cell_w + gap), gap + r * (h + gap)
        for im in parts:
            sheet.paste(im, (x, y))
            x += w + 1
    sheet.save(path)
