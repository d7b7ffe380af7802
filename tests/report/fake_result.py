"""A small result folder and the cached stage folders behind it, written without running the pipeline."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from pipeline.config import load_config
from pipeline.geometry.cameras import Camera

RES = 48
METRICS = {"n_curves": 4, "n_curves_stage1": 2, "n_curves_stage2": 2, "coverage": 0.02, "coverage_rms": 0.1414,
           "precision": 0.01, "line_chamfer": 3.5, "line_precision": 0.6, "line_recall": 0.5, "line_f": 0.545,
           "loop_rate": 0.1, "turning": 2.5, "crossings": 0.2, "lpips": None, "clip_img": None, "seed": 0,
           "line_chamfer_views": 24, "preset": "smoke", "encoder": "lines", "encoder_requested": "lines",
           "encoder_stage1": "lines", "encoder_stage2": "lines", "encoder_warnings": [],
           "warnings": ["mesh had 3 duplicate faces; removed"], "perceptual_note": "no weights here",
           "seconds": {"clean": 1.0, "render_train": 2.0, "stage1": 3.0, "stage2": 4.0, "eval": 1.5},
           "mesh": {"source": "/data/toy.obj"}}


def _png(path: Path, a: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray((np.clip(a, 0, 1) * 255).astype(np.uint8)).save(path)


def _render_folder(folder: Path, cams: list[Camera], depth: bool, albedo: bool = False) -> None:
    folder.mkdir(parents=True)
    (folder / "cameras.json").write_text(json.dumps({"cameras": [c.to_dict() for c in cams]}))
    yy, xx = np.mgrid[0:RES, 0:RES] / RES
    disc = ((xx - 0.5) ** 2 + (yy - 0.5) ** 2) < 0.12
    for i in range(len(cams)):
        _png(folder / "surface" / f"{i:04d}.png", np.where(disc[..., None], [0.7, 0.5, 0.4], 1.0))
        ring = np.abs(np.sqrt((xx - 0.5) ** 2 + (yy - 0.5) ** 2) - 0.346) < 0.02
        _png(folder / "freestyle" / f"{i:04d}.png", 1.0 - ring)
        if albedo:  # two colours split at the middle row (one texture line per view); RGBA, alpha = the disc
            rgb = np.where(yy[..., None] < 0.5, [0.9, 0.2, 0.1], [0.1, 0.3, 0.9])
            _png(folder / "albedo" / f"{i:04d}.png", np.concatenate([rgb * disc[..., None], disc[..., None]], axis=2))
        if depth:
            (folder / "depth").mkdir(exist_ok=True)
            np.save(folder / "depth" / f"{i:04d}.npy", np.where(disc, 2.0, np.inf).astype(np.float32))


def make_result(root: Path, name: str = "toy", metrics: dict | None = None, textured: bool = False
                ) -> tuple[Path, Path]:
    """(result folder, cache root). The cache holds eval -> render_novel and render_train folders; ``textured``:
    the novel views also hold albedo and depth renders (a mesh with an appearance)."""
    cache = root / "cache" / "hash0"
    if not (cache / "eval-ev1").is_dir():  # one cache serves every result made under root
        novel = [Camera(e, a, res=RES) for e in (5.0, 20.0) for a in range(15, 360, 30)]
        _render_folder(cache / "render_novel-nov1", novel, depth=False, albedo=textured)
        _render_folder(cache / "render_train-trn1", [Camera(10.0, a, res=RES) for a in range(0, 360, 40)], depth=True)
        (cache / "eval-ev1").mkdir()
        (cache / "eval-ev1" / "stage_info.json").write_text(json.dumps(
            {"stage": "eval", "inputs": {"render_novel": "nov1", "stage2": "s2"}}))
        (cache / "stage2-s2").mkdir()
        (cache / "stage2-s2" / "stage_info.json").write_text(json.dumps({"inputs": {"render_train": "trn1"}}))
    out = root / name
    out.mkdir(parents=True)
    (out / ".wir3d-run.json").write_text(json.dumps({"key": "ev1", "mesh": "/data/toy.obj"}))
    rng = np.random.default_rng(0)
    curves = [{"points": (rng.normal(size=(4, 3)) * 0.4).tolist(), "stage": s} for s in (1, 1, 2, 2)]
    (out / "curves.json").write_text(json.dumps({"format": "wir3d-curves", "version": 1, "frame": "normalized",
                                                 "normalization": {"center": [0, 0, 0], "scale": 1.0},
                                                 "curves": curves}))
    (out / "metrics.json").write_text(json.dumps(metrics or METRICS))
    (out / "config.toml").write_text(load_config("smoke").to_toml())
    frames = [Image.fromarray(np.full((32, 64, 3), 60 * k, np.uint8)) for k in range(3)]
    frames[0].save(out / "turntable.gif", save_all=True, append_images=frames[1:], duration=100, loop=0)
    _png(out / "contact_sheet.png", np.full((16, 32), 0.5))
    return out, root / "cache"
