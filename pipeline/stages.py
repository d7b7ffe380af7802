"""The pipeline's stages as plain functions over folders (the luigi tasks only wire files to them).

Each function reads its inputs from the folders of earlier stages and writes its own folder. Cache keys
(:func:`stage_keys`) hash a stage's own parameters together with the keys of its inputs.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from . import curves as C
from .cache import atomic_write_json, hash_json
from .cameras import Camera, novel_views, view_grid, make_camera
from .config import Config, StageConfig


CODE_VERSION = {"clean": 1, "render": 1, "stage": 4, "eval": 2}  # bump when a stage changes results
Log = Callable[[str], None]


def _nolog(msg: str) -> None:
    pass


# ---------------------------------------------------------------------------------------------
# keys and views
# ---------------------------------------------------------------------------------------------
def stage_keys(cfg: Config, mesh_hash: str, keypoints_hash: str = "") -> dict[str, str]:
    """Cache key of every stage: its parameters plus the keys of its inputs."""
    d = cfg.to_dict()
    # Canny thresholds shape stage-II targets only: they are keyed there, not in the renders.
    canny = {n: d["render"].pop(n) for n in ("canny_sigma", "canny_low", "canny_high")}
    k: dict[str, str] = {}
    k["clean"] = hash_json({"mesh": mesh_hash, "cfg": d["mesh"], "v": CODE_VERSION["clean"]})
    k["render_train"] = hash_json({"in": k["clean"], "views": d["views"], "render": d["render"],
                                   "v": CODE_VERSION["render"]})
    k["render_novel"] = hash_json({"in": k["clean"], "render": d["render"], "res": cfg.eval.res, "kinds": 2,
                                   "cam": [cfg.views.radius, cfg.views.fov_deg], "v": CODE_VERSION["render"]})
    k["render_turntable"] = hash_json({"in": k["clean"], "render": d["render"],
                                       "tt": [cfg.eval.turntable_views, cfg.eval.turntable_res, cfg.eval.turntable_elev],
                                       "cam": [cfg.views.radius, cfg.views.fov_deg], "v": CODE_VERSION["render"]})
    run = {"seed": cfg.run.seed, "encoder": cfg.run.encoder, "weights": cfg.run.weights_dir}
    k["stage1"] = hash_json({"in": k["render_train"], "stage": d["stage1"], "run": run,
                             "width": cfg.render.line_width_at_512, "v": CODE_VERSION["stage"]})
    k["stage2"] = hash_json({"in": k["stage1"], "stage": d["stage2"], "run": run, "kp": keypoints_hash, "canny": canny,
                             "width": cfg.render.line_width_at_512, "v": CODE_VERSION["stage"]})
    k["eval"] = hash_json({"in": [k["stage2"], k["render_novel"], k["render_turntable"]], "eval": d["eval"],
                           "v": CODE_VERSION["eval"]})
    return k


def training_cameras(cfg: Config) -> list[Camera]:
    v = cfg.views
    return view_grid(v.n_elev, v.n_azim, (v.elev_min, v.elev_max), v.radius, v.fov_deg, v.res)


def novel_cameras(cfg: Config) -> list[Camera]:
    return novel_views(cfg.views.radius, cfg.views.fov_deg, cfg.eval.res)


def turntable_cameras(cfg: Config) -> list[Camera]:
    n = cfg.eval.turntable_views
    return [make_camera(cfg.eval.turntable_elev, 360.0 * i / n, cfg.views.radius, cfg.views.fov_deg,
                        cfg.eval.turntable_res) for i in range(n)]


# ---------------------------------------------------------------------------------------------
# mesh and renders
# ---------------------------------------------------------------------------------------------
def clean(mesh_path: str | Path, cfg: Config, out_dir: Path, log: Log = _nolog) -> dict:
    """CleanMesh: load, validate, repair, normalise, decimate a render copy; writes mesh.npz & co."""
    from .mesh import clean_mesh, write_clean_mesh

    t0 = time.perf_counter()
    res = clean_mesh(mesh_path, decimate_above=cfg.mesh.decimate_above, decimate_target=cfg.mesh.decimate_target,
                     merge_tolerance=cfg.mesh.merge_tolerance, log=log)
    paths = write_clean_mesh(res, out_dir)
    meta_path = out_dir / "mesh_meta.json"
    meta = json.loads(meta_path.read_text()) if meta_path.is_file() else dict(res.meta)
    meta["seconds"] = time.perf_counter() - t0
    atomic_write_json(meta_path, meta)
    return {"paths": {k: str(v) for k, v in paths.items()}, "seconds": meta["seconds"]}


def render(clean_dir: Path, cameras: list[Camera], cfg: Config, out_dir: Path, kinds: tuple[str, ...],
           threads: int = 0, progress: Callable[[int, int], None] | None = None) -> dict:
    """Blender renders of the cleaned mesh's render copy for ``cameras``."""
    from .raster import stroke_width_px
    from .render import RenderSettings, render_views

    res = cameras[0].res
    settings = RenderSettings(res=res, line_width_px=stroke_width_px(res, cfg.render.line_width_at_512),
                              hidden_lines=cfg.render.hidden_lines, crease_angle_deg=cfg.render.crease_angle_deg,
                              freestyle_samples=cfg.render.freestyle_samples,
                              surface_samples=cfg.render.surface_samples)
    tex = clean_dir / "texture.png"
    t0 = time.perf_counter()
    info = render_views(clean_dir / "render_mesh.npz", cameras, out_dir, settings=settings,
                        texture=tex if tex.is_file() else None, kinds=kinds, threads=threads, progress=progress)
    info = dict(info) if isinstance(info, dict) else {}
    info["seconds"] = time.perf_counter() - t0
    atomic_write_json(out_dir / "render_info.json", info)
    return info


def load_clean_mesh(clean_dir: Path) -> tuple[np.ndarray, np.ndarray, dict]:
    """(V, 3) vertices, (F, 3) faces of the full-resolution cleaned mesh, and its meta."""
    d = np.load(clean_dir / "mesh.npz")
    meta = json.loads((clean_dir / "mesh_meta.json").read_text())
    return d["vertices"], d["faces"], meta


# ---------------------------------------------------------------------------------------------
# optimisation stages
# ---------------------------------------------------------------------------------------------
def _stage_image_loss(stage: int, st: StageConfig, cfg: Config, renders, keypoints: torch.Tensor | None,
                      log: Log) -> tuple[object, dict]:
    """Build the stage's image loss; returns (loss, info with the encoder actually used)."""
    from .losses import LineLoss
    from .targets import stage2_line_targets

    info: dict = {"requested": cfg.run.encoder}
    mode = cfg.run.encoder
    choice = None
    if mode != "lines":
        from .encoders import resolve_encoder

        choice = resolve_encoder(mode, st.clip_model, weights_dir=cfg.run.weights_dir or None,
                                 seed=cfg.run.seed + stage)
        if choice.warning:
            log(f"warning: {choice.warning}")
            info["warning"] = choice.warning
        mode = choice.mode
    info["encoder"] = mode
    if mode == "lines":
        if stage == 1:
            if renders.freestyle is None:
                raise RuntimeError("stage I needs Freestyle renders")
            targets = renders.freestyle
        else:
            r = cfg.render
            targets = stage2_line_targets(renders, sigma=r.canny_sigma, low=r.canny_low, high=r.canny_high)
        loss = LineLoss(targets, levels=st.pyramid_levels, w_pyramid=st.w_pyramid, w_chamfer=st.w_chamfer,
                        n_target_points=st.chamfer_target_points, seed=cfg.run.seed + stage)
        return loss, info
    from .semantic import SemanticLoss, build_lpips, keypoint_weight_maps

    info["clip_model"] = st.clip_model
    if stage == 1:
        rgb = (1.0 - renders.freestyle).expand(-1, 3, -1, -1).contiguous()
        wmaps = None
    else:
        rgb = renders.surface
        wmaps = None
        if keypoints is not None and st.use_keypoints:
            info["keypoints"] = int(len(keypoints))
            wmaps = keypoint_weight_maps(keypoints, renders.cameras, renders.depth, sigma=st.keypoint_sigma,
                                         base=st.keypoint_base, res=renders.res)
    lp = None
    if st.lpips_weight > 0:
        lp = build_lpips("vgg-random" if mode == "clip-random" else "vgg",
                         weights_dir=cfg.run.weights_dir or None)
    loss = SemanticLoss(choice.encoder, rgb, layer_weights=tuple(st.layer_weights), fc_weight=st.fc_weight,
                        fc_distance=st.fc_distance, num_augs=st.num_augs, weight_maps=wmaps,
                        lpips_weight=st.lpips_weight, lpips_model=lp, seed=cfg.run.seed + stage)
    return loss, info


def optimize(stage: int, cfg: Config, clean_dir: Path, render_dir: Path, out_dir: Path, *,
             prev_dir: Path | None = None, keypoints: str | Path | None = None, checkpoint: Path | None = None,
             signature: str = "", log: Log = _nolog,
             progress: Callable[[int, int, dict], None] | None = None) -> dict:
    """Stage I (``stage=1``) or stage II (``stage=2``): writes ``curves.json`` and ``stage.json``.

    ``keypoints`` is a JSON file of [x, y, z] in original mesh coordinates (localized loss, stage II).
    """
    from .metrics import sample_surface
    from .optimize import StageInputs, optimize_stage
    from .raster import stroke_width_px
    from .sdf import MeshDistance
    from .targets import load_render_set

    st: StageConfig = cfg.stage1 if stage == 1 else cfg.stage2
    t0 = time.perf_counter()
    V, F, meta = load_clean_mesh(clean_dir)
    renders = load_render_set(render_dir)
    kp = None
    if keypoints:
        from .semantic import load_keypoints

        kp = load_keypoints(keypoints, meta["normalization"]["center"], meta["normalization"]["scale"])
    frozen = None
    if prev_dir is not None and (prev_dir / "curves.json").is_file():
        frozen = read_stage_output(prev_dir)[0]
    surf = sample_surface(V, F, n=st.init_surface_points, seed=cfg.run.seed + 11 * stage)
    if not st.enabled or st.n_curves == 0:
        out_curves = torch.zeros(0, 4, 3)
        info = {"encoder": "none", "skipped": True}
        result = None
    else:
        loss, info = _stage_image_loss(stage, st, cfg, renders, kp, log)
        init = C.init_curves(surf, st.n_curves, sigma=st.init_sigma, seed=cfg.run.seed + 1000 * stage,
                             existing=frozen)
        mesh = MeshDistance(V, F) if st.w_adherence > 0 else None
        inp = StageInputs(cameras=renders.cameras, loss=loss, init=init, surface_points=surf, mesh=mesh,
                          frozen=frozen, width=stroke_width_px(renders.res, cfg.render.line_width_at_512))
        result = optimize_stage(inp, st, seed=cfg.run.seed + stage, checkpoint=checkpoint, signature=signature,
                                progress=progress, desc=f"stage {'I' * stage}")
        out_curves = result.curves
    all_curves = out_curves if frozen is None else torch.cat([frozen, out_curves])
    stages = [1] * (0 if frozen is None else len(frozen)) + [stage] * len(out_curves)
    _write_stage_curves(out_dir / "curves.json", all_curves, stages)
    summary = {"stage": stage, "encoder": info.get("encoder"), "encoder_info": info,
               "n_curves_stage": int(len(out_curves)), "n_curves_total": int(len(all_curves)),
               "seconds": time.perf_counter() - t0}
    if result is not None:
        summary.update({"best_iter": result.best_iter, "best_val": result.best_val,
                        "iterations": result.iterations, "respawned": result.respawned,
                        "resumed_from": result.resumed_from, "optimize_seconds": result.seconds,
                        "history": result.history})
    atomic_write_json(out_dir / "stage.json", summary)
    return summary


def _write_stage_curves(path: Path, curves: torch.Tensor, stages: list[int]) -> None:
    atomic_write_json(path, {"curves": curves.detach().double().tolist(), "stages": stages})


def read_stage_output(path: Path) -> tuple[torch.Tensor, list[int]]:
    """A stage folder's curves (N, 4, 3) (frozen ones first) and the stage number of each."""
    d = json.loads((path / "curves.json").read_text())
    return torch.tensor(d["curves"], dtype=torch.float32).reshape(-1, 4, 3), list(d["stages"])


# ---------------------------------------------------------------------------------------------
# evaluation and final outputs
# ---------------------------------------------------------------------------------------------
def evaluate(cfg: Config, clean_dir: Path, final_stage_dir: Path, novel_dir: Path | None,
             turntable_dir: Path | None, out_dir: Path) -> dict:
    """Metrics of notes/metrics.md plus the turntable; writes ``metrics.json`` and ``turntable.gif``."""
    from . import metrics as M
    from .export import render_curves, write_turntable_gif
    from .targets import load_render_set

    t0 = time.perf_counter()
    V, F, _ = load_clean_mesh(clean_dir)
    curves, stages = read_stage_output(final_stage_dir)
    m: dict = {"n_curves": int(len(curves)),
               "n_curves_stage1": int(sum(1 for s in stages if s == 1)),
               "n_curves_stage2": int(sum(1 for s in stages if s == 2)),
               "preset": cfg.preset}
    cnp = curves.double().numpy()
    if len(curves):
        cov = M.coverage(V, F, cnp, n_surface=cfg.eval.n_surface, n_per_curve=cfg.eval.n_per_curve, seed=0)
        m["coverage"] = float(cov)
        m["coverage_rms"] = float(np.sqrt(cov))
        m["precision"] = float(M.precision(V, F, cnp))
    else:
        m["coverage"] = m["coverage_rms"] = m["precision"] = None
    m["line_chamfer"] = m["lpips"] = m["clip_img"] = None
    m["hidden_lines"] = cfg.render.hidden_lines
    m["perceptual_note"] = "no novel-view surface renders"
    if novel_dir is not None and len(curves):
        novel = load_render_set(novel_dir)
        width = cfg.render.line_width_at_512
        ink = render_curves(curves, novel.cameras, width_at_512=width)
        m["line_chamfer"] = float(M.mean_line_chamfer(list(ink[:, 0].numpy()), list(novel.freestyle[:, 0].numpy())))
        m["line_chamfer_views"] = len(novel.cameras)
        m["line_chamfer_res"] = novel.res
        if novel.surface is not None:  # perceptual metrics are defined at 224^2
            ink224 = render_curves(curves, [c.with_res(224) for c in novel.cameras], width_at_512=width)
            m.update(M.perceptual_metrics(ink224, M.resize224(novel.surface), weights_dir=cfg.run.weights_dir or None))
    if turntable_dir is not None:
        rs = load_render_set(turntable_dir)
        ink = render_curves(curves, rs.cameras, width_at_512=cfg.render.line_width_at_512)
        write_turntable_gif(out_dir / "turntable.gif", ink, rs.surface)
    m["eval_seconds"] = time.perf_counter() - t0
    atomic_write_json(out_dir / "metrics.json", m)
    return m


def finalize(cfg: Config, clean_dir: Path, stage1_dir: Path, final_dir: Path, eval_dir: Path,
             train_render_dir: Path, out: Path) -> dict:
    """Write the result folder: curves.json, metrics.json, turntable.gif, config.toml (+ contact sheet).

    ``curves.json`` is written last, once every input exists, so a failed run writes no curves.json.
    """
    from .cache import atomic_write_bytes, atomic_write_text
    from .export import curves_document, write_curves_json

    meta = json.loads((clean_dir / "mesh_meta.json").read_text())
    norm = meta["normalization"]
    curves, stages = read_stage_output(final_dir)
    metrics = json.loads((eval_dir / "metrics.json").read_text())
    s1 = json.loads((stage1_dir / "stage.json").read_text())
    s2 = json.loads((final_dir / "stage.json").read_text())
    encs = [s["encoder"] for s in (s1, s2) if s.get("encoder") not in (None, "none")]
    encoder = encs[0] if encs and all(e == encs[0] for e in encs) else "+".join(encs) or "none"
    render_info = {}
    ri = train_render_dir / "render_info.json"
    if ri.is_file():
        render_info = json.loads(ri.read_text())
    metrics.update({
        "encoder": encoder,
        "encoder_requested": cfg.run.encoder,
        "encoder_stage1": s1.get("encoder"), "encoder_stage2": s2.get("encoder"),
        "encoder_warnings": [w for w in (s1.get("encoder_info", {}).get("warning"),
                                         s2.get("encoder_info", {}).get("warning")) if w],
        "seed": cfg.run.seed,
        "seconds": {"clean": meta.get("seconds"), "render_train": render_info.get("seconds"),
                    "stage1": s1.get("seconds"), "stage2": s2.get("seconds"),
                    "eval": metrics.get("eval_seconds")},
        "stage1": {k: s1.get(k) for k in ("best_iter", "best_val", "iterations", "respawned", "n_curves_stage")},
        "stage2": {k: s2.get(k) for k in ("best_iter", "best_val", "iterations", "respawned", "n_curves_stage")},
        "mesh": {k: meta.get(k) for k in ("source", "textured") if k in meta},
    })
    if encoder == "clip-random" or "clip-random" in encoder:
        metrics["label"] = "clip-random: randomly initialised CLIP networks (tests/timing only, not a quality result)"
    atomic_write_text(out / "config.toml", cfg.to_toml())
    atomic_write_bytes(out / "turntable.gif", (eval_dir / "turntable.gif").read_bytes())
    sheet = train_render_dir / "contact_sheet.png"
    if sheet.is_file():
        atomic_write_bytes(out / "contact_sheet.png", sheet.read_bytes())
    atomic_write_json(out / "metrics.json", metrics)
    write_curves_json(out / "curves.json", curves_document(
        [(s, curves[[i for i, x in enumerate(stages) if x == s]]) for s in sorted(set(stages))],
        norm["center"], norm["scale"]))
    return metrics
