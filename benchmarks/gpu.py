"""Seconds per iteration of stage I and stage II of the ``paper`` preset on a GPU, peak GPU memory, and the
GPU cost of the preprocessing (neural SDF steps, keypoint features).

Run from the repository root (``make gpu-check`` runs it after the CUDA tests)::

    .venv/bin/python -m benchmarks.gpu              # needs CUDA; writes benchmarks/results/gpu.json
    .venv/bin/python -m benchmarks.gpu --smoke      # tiny sizes on any device (a self-check; writes nothing
                                                    # unless --out is given)

Every network has random weights of the exact architectures (CLIP ``clip-random`` RN101 / RN50x16,
LPIPS ``vgg-random``, the SDF at the authors' size), so the cost is that of the real checkpoints. The
targets are synthetic line images and colours at the preset's 150 views of 400^2. A stage runs through the
real loop (:func:`pipeline.optimize.loop.optimize_stage`) on ``run.device``, with the paper's settings
(20 curves, 48 samples, one view per step, 4 augmentations, ``run.amp``, stage II with the 20 stage-I curves
frozen, the keypoint weight maps of 20 keypoints, LPIPS 0.1, the neural SDF as the adherence distance):
seconds per iteration = (time of ``n2`` iterations - time of ``n1``) / (n2 - n1), which cancels the set-up
and the final validation. Goal (issue 8): <= 0.05 s (stage I) and <= 0.15 s (stage II) on one H100.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make the repository root importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from pipeline.config import load_config
from pipeline.config.budget import stage_curves
from pipeline.geometry.cameras import project
from pipeline.geometry.curves import evaluate, random_walk_curves
from pipeline.models.device import device_label, resolve_device, use_amp
from pipeline.raster import rasterize_polylines, stroke_width_px

RESULTS = Path(__file__).resolve().parent / "results" / "gpu.json"
GOAL = {"stage1_s_per_iter": 0.05, "stage2_s_per_iter": 0.15}


def _sync(dev: torch.device) -> None:
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)


def _curves(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    starts = torch.randn(n, 3, generator=g)
    starts = 0.8 * starts / starts.norm(dim=1, keepdim=True)
    return random_walk_curves(starts, 0.04, g)


def _targets(cams, res: int, seed: int) -> torch.Tensor:
    """(V, 3, res, res) RGB: 40 random strokes per view on white, tinted per view."""
    out = []
    for i in range(0, len(cams), 25):
        sub = cams[i:i + 25]
        with torch.no_grad():
            ink = rasterize_polylines(project(evaluate(_curves(40, seed + i), 32), sub)[0], res, 2.5)
        tint = torch.linspace(0.2, 0.8, len(sub)).view(-1, 1, 1, 1)
        out.append(1.0 - ink * torch.cat([tint, 1 - tint, 0.5 * torch.ones_like(tint)], 1))
    return torch.cat(out)


def stage_timing(stage: int, cfg, dev: torch.device, n1: int, n2: int) -> dict:
    from pipeline.geometry.distance import NeuralDistance
    from pipeline.keypoints.maps import keypoint_weight_maps
    from pipeline.losses.semantic import SemanticLoss
    from pipeline.models.encoder import resolve_encoder
    from pipeline.models.lpips import build_lpips
    from pipeline.models.sdf import SDFNet
    from pipeline.optimize.loop import StageInputs, optimize_stage
    from pipeline.stages.render import training_cameras

    st = cfg.stage1 if stage == 1 else cfg.stage2
    cams = training_cameras(cfg)
    res = cams[0].res
    t0 = time.perf_counter()
    rgb = _targets(cams, res, seed=stage)
    enc = resolve_encoder("clip-random", st.clip_model, device=dev, seed=stage, half=use_amp(cfg.run.amp, dev)).encoder
    lp = build_lpips("vgg-random") if st.lpips_weight > 0 else None
    wmaps = None
    if stage == 2 and st.use_keypoints:
        kp = evaluate(_curves(cfg.keypoints.count, 7), 2)[:, 0]
        wmaps = keypoint_weight_maps(kp, cams, None, sigma=st.keypoint_sigma, base=st.keypoint_base, res=res)
    loss = SemanticLoss(enc, rgb, layer_weights=tuple(st.layer_weights), fc_weight=st.fc_weight,
                        fc_distance=st.fc_distance, num_augs=st.num_augs, weight_maps=wmaps,
                        lpips_weight=st.lpips_weight, lpips_model=lp, seed=stage)
    s = cfg.sdf
    sdf = SDFNet(s.n_features, s.feature_scale, s.hidden, s.layers, seed=0).to(dev).eval()
    for p in sdf.parameters():
        p.requires_grad_(False)
    setup_s = time.perf_counter() - t0
    frozen = _curves(stage_curves(cfg, 1), 11) if stage == 2 else None
    surface = np.random.default_rng(0).normal(size=(2000, 3))
    surface = 0.8 * surface / np.linalg.norm(surface, axis=1, keepdims=True)
    inp = StageInputs(cameras=cams, loss=loss, init=_curves(stage_curves(cfg, stage), 3), surface_points=surface,
                      mesh=NeuralDistance(sdf), frozen=frozen, width=stroke_width_px(res, cfg.render.line_width_at_512),
                      device=dev)
    times = {}
    for n in (n1, n2):
        run = dataclasses.replace(st, iterations=n, val_every=10 ** 9, checkpoint_every=10 ** 9, n_val_views=1)
        if dev.type == "cuda":
            torch.cuda.reset_peak_memory_stats(dev)
        _sync(dev)
        t = time.perf_counter()
        optimize_stage(inp, run, seed=stage, show_bar=False)
        _sync(dev)
        times[n] = time.perf_counter() - t
    per = (times[n2] - times[n1]) / (n2 - n1)
    peak = torch.cuda.max_memory_allocated(dev) / 2 ** 30 if dev.type == "cuda" else None
    return {"s_per_iter": round(per, 4), "peak_gpu_gib": None if peak is None else round(peak, 2),
            "clip_model": st.clip_model, "amp": use_amp(cfg.run.amp, dev), "views": len(cams), "res": res,
            "n_curves": stage_curves(cfg, stage), "frozen": 0 if frozen is None else len(frozen), "lpips": st.lpips_weight,
            "setup_s": round(setup_s, 2), "timed_iterations": [n1, n2],
            "projected_stage_s": round(per * st.iterations, 1)}


def sdf_timing(cfg, dev: torch.device, steps: int) -> dict:
    """Seconds per SDF step at the preset's size (an icosphere target), projected to ``sdf.steps``."""
    import trimesh

    from pipeline.geometry.distance import MeshDistance
    from pipeline.models.sdf import fit_sdf

    m = trimesh.creation.icosphere(subdivisions=4, radius=0.8)
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    s = cfg.sdf
    kw = dict(n_features=s.n_features, scale=s.feature_scale, hidden=s.hidden, layers=s.layers, batch=s.batch, lr=s.lr,
              train_points=s.train_points, near_sigmas=tuple(s.near_sigmas), uniform_fraction=s.uniform_fraction,
              eval_points=s.eval_points, eval_band=s.eval_band, device=dev)
    _, short = fit_sdf(V, F, MeshDistance(V, F), steps=10, **kw)
    _, meta = fit_sdf(V, F, MeshDistance(V, F), steps=steps, **kw)
    per = (meta["train_seconds"] - short["train_seconds"]) / (steps - 10)
    return {"s_per_step": round(per, 5), "data_s": meta["data_seconds"], "steps_timed": steps,
            "projected_fit_s": round(meta["data_seconds"] + per * s.steps, 1), "fit_error_after_timed_steps":
            round(meta["fit_error"], 5)}


def keypoint_timing(cfg, dev: torch.device, n_vertices: int) -> dict:
    """Encoding every training view with the keypoint CLIP model, back-projection onto ``n_vertices`` and
    KMeans (random visibility: the cost, not the result)."""
    from pipeline.keypoints.detect import backproject, clip_feature_maps, cluster_keypoints
    from pipeline.models.encoder import resolve_encoder
    from pipeline.stages.render import training_cameras

    k = cfg.keypoints
    cams = training_cameras(cfg)
    rgb = _targets(cams, cams[0].res, seed=5)
    enc = resolve_encoder("clip-random", k.clip_model, device=dev, seed=5, half=use_amp(cfg.run.amp, dev)).encoder
    g = torch.Generator().manual_seed(0)
    p = torch.rand(len(cams), n_vertices, 2, generator=g)
    vis = torch.rand(len(cams), n_vertices, generator=g) > 0.7
    _sync(dev)
    t = time.perf_counter()
    feats, counts = backproject(clip_feature_maps(enc, rgb, k.clip_layer, range(len(cams))), p, vis)
    _sync(dev)
    t_feat = time.perf_counter() - t
    t = time.perf_counter()
    cluster_keypoints(feats, counts > 0, k.count, restarts=k.kmeans_restarts, seed=0)
    return {"views": len(cams), "vertices": n_vertices, "feature_dim": int(feats.shape[1]),
            "features_s": round(t_feat, 2), "kmeans_s": round(time.perf_counter() - t, 2)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--smoke", action="store_true", help="tiny sizes on any device (self-check)")
    ap.add_argument("--out", default="", help="JSON file (default benchmarks/results/gpu.json; --smoke: none)")
    args = ap.parse_args(argv)
    if not args.smoke and not torch.cuda.is_available():
        print("benchmarks/gpu.py needs a CUDA device (or --smoke for a self-check on the CPU)", file=sys.stderr)
        return 2
    over = {"run.device": "auto"}
    if args.smoke:
        over.update({"views.n_elev": 1, "views.n_azim": 3, "views.res": 64, "stage1.clip_model": "RN50",
                     "stage2.clip_model": "RN50", "keypoints.clip_model": "RN50", "sdf.hidden": 32,
                     "sdf.n_features": 16, "sdf.train_points": 5000, "sdf.eval_points": 200, "run.n_curves": 8,
                     "keypoints.count": 3, "keypoints.kmeans_restarts": 2,
                     "stage2.lpips_weight": 0.0})
    cfg = load_config("paper", over)
    dev = resolve_device(cfg.run.device)
    n1, n2 = (1, 3) if args.smoke else (10, 60)
    t0 = time.perf_counter()
    out = {"device": device_label(dev), "torch": torch.__version__, "cuda": torch.version.cuda,
           "host": platform.node(), "preset": "paper" + (" (smoke sizes)" if args.smoke else ""),
           "encoders": "clip-random / vgg-random (random weights, exact architectures)", "goal": GOAL}
    for stage in (1, 2):
        out[f"stage{stage}"] = stage_timing(stage, cfg, dev, n1, n2)
        print(f"stage {'I' * stage}: {out[f'stage{stage}']['s_per_iter']:.4f} s/iter, "
              f"peak {out[f'stage{stage}']['peak_gpu_gib']} GiB", flush=True)
    out["sdf"] = sdf_timing(cfg, dev, 30 if args.smoke else 1000)
    print(f"SDF: {out['sdf']['s_per_step'] * 1000:.2f} ms/step, projected fit {out['sdf']['projected_fit_s']} s", flush=True)
    out["keypoints"] = keypoint_timing(cfg, dev, 500 if args.smoke else 35000)
    print(f"keypoints: features {out['keypoints']['features_s']} s, KMeans {out['keypoints']['kmeans_s']} s", flush=True)
    out["meets_goal"] = {"stage1": out["stage1"]["s_per_iter"] <= GOAL["stage1_s_per_iter"],
                         "stage2": out["stage2"]["s_per_iter"] <= GOAL["stage2_s_per_iter"]}
    out["seconds"] = round(time.perf_counter() - t0, 1)
    path = Path(args.out) if args.out else (None if args.smoke else RESULTS)
    if path is not None:
        from pipeline.io.atomic import atomic_write_json

        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, out)
        print(f"wrote {path}")
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
