"""The folders the applications write: a refined result folder, a deformed mesh folder.

A refined result folder is a result folder like ``Abstract``'s (``config.toml``, ``metrics.json``,
``turntable.gif``, every export of :mod:`pipeline.export`, ``curves.json`` last) whose ``curves.json``
holds the run's curves followed by the new ones (``"stage": "refine"``, each with the index of its
``"keypoint"``) and the keypoints used. A deformation folder holds ``deformed.obj`` (+ ``.mtl`` and
``texture.png``), ``edited_curves.json`` and ``deform.json`` (the edits, settings and timings).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from ..io.atomic import atomic_write_bytes, atomic_write_json, atomic_write_text
from .result import RunResult

__all__ = ["write_refine_result", "deform_result"]


def write_refine_result(out: Path, run: RunResult, new_curves: torch.Tensor, owner: np.ndarray,
                        keypoints: dict, info: dict, folders: dict[str, Path], warnings: list[str]) -> dict:
    """Write the refined result folder ``out``; returns its metrics.

    Args:
        new_curves: (K * m, 4, 3) refinement curves, normalised frame; owner: (K * m,) their keypoints.
        keypoints: ``{"file", "points" (original coordinates), "normalized"}`` for ``curves.json``.
        info: the refinement summary (views used, best iteration, ...).
        folders: the run's stage folders (``clean``, ``render_turntable``).
    """
    from ..export import ExportContext, export_result
    from ..export.curves_json import STAGE_REFINE
    from ..export.turntable import write_turntable
    from ..geometry.distance import raycasting_scene
    from ..render.targets import load_render_set
    from ..stages.clean import load_clean_mesh

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    curves = torch.cat([run.curves.float(), new_curves.float()])
    stages = [int(s) for s in run.stages] + [STAGE_REFINE] * len(new_curves)
    # the run's curves keep their texture-stroke marks (curves.json and the exports' stroke kinds)
    per_curve = [{k: c[k] for k in ("texture",) if k in c} for c in run.doc["curves"]] + \
        [{"keypoint": int(k)} for k in owner]
    cfg = run.cfg
    V, F, _ = load_clean_mesh(folders["clean"])
    write_turntable(out / "turntable.gif", curves, load_render_set(folders["render_turntable"]),
                    raycasting_scene(V, F), width_at_512=cfg.render.line_width_at_512, hidden=cfg.eval.turntable_hidden)
    atomic_write_text(out / "config.toml", (run.folder / "config.toml").read_text())
    metrics = {
        "refine_of": str(run.folder.resolve()), "n_curves": int(len(curves)),
        "n_curves_refine": int(len(new_curves)), "keypoints": len(keypoints["points"]),
        "encoder": info.get("encoder"), "encoder_stage1": run.encoder(1), "encoder_stage2": run.encoder(2),
        "mesh": run.metrics.get("mesh", {"source": run.mesh}), "refine": info, "warnings": warnings,
        "note": "the quality metrics below 'source_metrics' are those of the run before refinement",
        "source_metrics": run.metrics,
    }
    atomic_write_json(out / "metrics.json", metrics)
    ctx = ExportContext(cfg=cfg, folders=dict(folders), doc_extra={"keypoints": keypoints}, curve_extra=per_curve)
    export_result(curves, stages, run.frame, out, context=ctx)
    return metrics


def deform_result(out: Path, run: RunResult, clean: Path, edits: list, settings, edit_file: Path) -> dict:
    """Deform the run's cleaned mesh with ``edits`` and write the deformation folder ``out``.

    Returns the summary written to ``deform.json`` (timings, largest vertex displacement in original units).
    """
    from ..export.curves_json import curves_document, write_curves_json
    from ..stages.clean import load_clean_mesh
    from .deform import Skinning, write_deformed_obj
    from .edits import apply_edits

    out = Path(out)
    V, F, meta = load_clean_mesh(clean)
    with np.load(clean / "mesh.npz") as d:
        uv = np.asarray(d["uv"], np.float64) if "uv" in d.files else None
    t0 = time.perf_counter()
    skin = Skinning.build(V, run.curves.double().numpy(), settings)
    t1 = time.perf_counter()
    edited = apply_edits(run.curves.double().numpy(), edits, run.frame)
    Vd = skin.deform(edited)
    t2 = time.perf_counter()
    frame = run.frame
    tex = clean / "texture.png"
    path = write_deformed_obj(out, frame.to_original(Vd), F, uv, tex if tex.is_file() else None)
    groups = [(s, torch.from_numpy(edited[run.stages == s])) for s in sorted(set(run.stages.tolist()))]
    write_curves_json(out / "edited_curves.json", curves_document(groups, frame))
    moved = np.linalg.norm(Vd - V, axis=1) * frame.scale
    summary = {"run": str(run.folder.resolve()), "edit_file": str(Path(edit_file).resolve()),
               "edits": [e.to_json() for e in edits], "settings": asdict(settings),
               "mesh": path.name, "vertices": int(len(V)), "faces": int(len(F)), "textured": uv is not None,
               "moved_vertices": int((moved > 1e-9 * frame.scale).sum()), "max_displacement": float(moved.max(initial=0.0)),
               "seconds": {"weights": round(t1 - t0, 4), "deform": round(t2 - t1, 4)}}
    atomic_write_json(out / "deform.json", summary)
    atomic_write_bytes(out / "edit.json", json.dumps([e.to_json() for e in edits], indent=1).encode() + b"\n")
    return summary
