"""The result folder a user opens: ``curves.json``, ``metrics.json``, ``turntable.gif``, ``config.toml``,
``contact_sheet.png`` (not cached: it is written from the cached stage folders on every run)."""

from __future__ import annotations

import json
from pathlib import Path

from ..config.schema import Config
from ..errors import print_warning
from ..geometry.frame import Frame
from ..io.atomic import atomic_write_bytes, atomic_write_json, atomic_write_text
from .optimize import read_stage_output
from .strokes import final_curves_stage
from .registry import STAGE_INFO

__all__ = ["finalize", "stage_warnings"]


def _json(path: Path) -> dict:
    return json.loads(path.read_text()) if path.is_file() else {}


def stage_warnings(folders: dict[str, Path]) -> list[str]:
    """Every warning recorded in the stage folders (in stage order, each once)."""
    out: list[str] = []
    for folder in folders.values():
        for w in _json(folder / STAGE_INFO).get("warnings", []):
            if w not in out:
                out.append(w)
    return out


def finalize(cfg: Config, folders: dict[str, Path], out: Path, run_started: float = 0.0) -> dict:
    """Write the result folder from the stage ``folders`` (by stage name) into ``out``.

    ``curves.json`` is written last, once every other file exists, so a failed run writes no curves.json.
    Warnings of cached stages are printed now (one line each); a stage that started after ``run_started`` (epoch
    seconds: this run's start) ran in this run, and its worker printed its warnings already.
    """
    from ..export import export_result

    meta = _json(folders["clean"] / "mesh_meta.json")
    frame = Frame.from_dict(meta["normalization"])
    curves, stages = read_stage_output(folders[final_curves_stage(cfg)])
    metrics = _json(folders["eval"] / "metrics.json")
    s1 = _json(folders["stage1"] / "stage.json")
    s2 = _json(folders["stage2"] / "stage.json")
    chosen = _json(folders["select"] / "stage.json") if "select" in folders else {}
    polished = _json(folders["polish"] / "stage.json") if "polish" in folders else {}
    final = _json(folders["strokes"] / "stage.json") if "strokes" in folders else {}
    textured = final.get("texture")
    encs = [s["encoder"] for s in (s1, s2) if s.get("encoder") not in (None, "none")]
    encoder = encs[0] if encs and all(e == encs[0] for e in encs) else "+".join(encs) or "none"
    seconds = {name: _json(f / STAGE_INFO).get("seconds") for name, f in folders.items()}
    warnings = stage_warnings(folders)
    fresh = set(stage_warnings({n: f for n, f in folders.items()
                                if run_started and (_json(f / STAGE_INFO).get("started") or 0.0) >= run_started}))
    for w in warnings:
        if w not in fresh:
            print_warning(w)
    metrics.update({
        "preset": cfg.preset,
        "encoder": encoder,
        "encoder_requested": cfg.run.encoder,
        "encoder_stage1": s1.get("encoder"), "encoder_stage2": s2.get("encoder"),
        "encoder_warnings": [w for w in (s1.get("encoder_info", {}).get("warning"),
                                         s2.get("encoder_info", {}).get("warning")) if w],
        "warnings": warnings,
        "seed": cfg.run.seed,
        "seconds": seconds,
        "stage1": {k: s1.get(k) for k in ("best_iter", "best_val", "iterations", "n_curves_stage", "init")},
        "stage2": {**{k: s2.get(k) for k in ("best_iter", "best_val", "iterations",
                                              "n_curves_stage", "init")},
                   "select": chosen.get("select"),
                   "polish": {k: v for k, v in (polished.get("polish") or {}).items() if k != "checks"} or None,
                   "strokes": final.get("strokes"), "texture_strokes": textured},
        "n_texture_curves": len((textured or {}).get("texture_curves", [])),
        "mesh": {k: meta.get(k) for k in ("source", "textured", "appearance", "interior", "floaters", "holes",
                                          "ground") if k in meta},
    })
    last = s2 if not s2.get("encoder_info", {}).get("skipped") else s1
    for k in ("device", "sdf_backend", "sdf_kind", "sdf_fit_error"):
        metrics[k] = last.get(k, s1.get(k))
    kp = last.get("keypoints") or {}
    metrics["keypoint_feature_kind"] = kp.get("feature_kind")
    metrics["keypoint_source"] = kp.get("source")
    points = (s1.get("init") or {}).get("contours_points")
    if points is not None:
        metrics["naive_points"] = points
    if "clip-random" in encoder:
        metrics["label"] = "clip-random: randomly initialised CLIP networks (tests/timing only, not a quality result)"
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "config.toml", cfg.to_toml())
    atomic_write_bytes(out / "turntable.gif", (folders["eval"] / "turntable.gif").read_bytes())
    for name in ("keypoints.json", "keypoints.png"):  # the keypoints stage II used (file or detected)
        src = folders["stage2"] / name
        if src.is_file():
            atomic_write_bytes(out / name, src.read_bytes())
    sheet = folders["render_train"] / "contact_sheet.png"
    if sheet.is_file():
        atomic_write_bytes(out / "contact_sheet.png", sheet.read_bytes())
    atomic_write_json(out / "metrics.json", metrics)
    from ..export.context import ExportContext

    tex = set((textured or {}).get("texture_curves", []))
    # marked only where the texture strokes looked at an appearance: a mesh without one keeps the curves.json of before
    drawn = textured is not None and textured.get("stop") != "no appearance"
    extra = [{"texture": i in tex} for i in range(len(curves))] if drawn else None
    export_result(curves, stages, frame, out, context=ExportContext(cfg=cfg, folders=dict(folders), curve_extra=extra))
    return metrics
