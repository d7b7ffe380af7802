"""StageI / StageII: optimise curves against the training renders; writes ``curves.json`` and ``stage.json``.

Stage II freezes the stage-I curves (read from its input folder) and adds its own. The image loss is the
CLIP semantic loss when the run's encoder is ``clip`` / ``clip-random``, else the weight-free line loss
(stage I: Freestyle targets; stage II: Freestyle united with the Canny edges of the surface renders).
Stage II's keypoints are the user's ``--keypoints`` file, else the DetectKeypoints output; the localized
loss uses them whenever there are any, ``init = "keypoints"`` starts curves at them. Everything runs on
``run.device``; the adherence distance is ``sdf.backend`` (:func:`pipeline.stages.sdf.adherence_distance`).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from ..config.budget import BUDGET_KEYS, budget_params, outline_count, stage_curves
from ..config.schema import Config, StageConfig
from ..errors import warn
from ..evidence.outlines import outline_curves
from ..geometry.frame import Frame
from ..io.atomic import atomic_write_json
from .clean import load_clean_mesh
from .registry import Stage, StageContext, Timings

__all__ = ["STAGE1", "STAGE2", "read_stage_output", "write_curves", "image_loss", "initial_curves"]


def image_loss(stage: int, st: StageConfig, cfg: Config, renders, keypoints: torch.Tensor | None,
               device: torch.device | str = "cpu") -> tuple[object, dict]:
    """The stage's image loss (on ``device``) and an info dict naming the encoder actually used."""
    from ..losses.line import LineLoss
    from ..render.targets import canny_ink, stage2_line_targets

    info: dict = {"requested": cfg.run.encoder}
    mode = cfg.run.encoder
    choice = None
    if mode != "lines":
        from ..models.device import use_amp
        from ..models.encoder import resolve_encoder

        choice = resolve_encoder(mode, st.clip_model, weights_dir=cfg.run.weights_dir or None,
                                 seed=cfg.run.seed + stage, device=device, half=use_amp(cfg.run.amp, device))
        if choice.warning:
            warn(choice.warning)
            info["warning"] = choice.warning
        mode = choice.mode
    info["encoder"] = mode
    if mode == "lines":
        r = cfg.render
        if not st.freestyle_targets:  # the surface renders only: their Canny edges
            targets = canny_ink(renders.surface, sigma=r.canny_sigma, low=r.canny_low, high=r.canny_high)
        elif st.canny_targets:
            targets = stage2_line_targets(renders, sigma=r.canny_sigma, low=r.canny_low, high=r.canny_high)
        else:
            if renders.freestyle is None:
                raise RuntimeError("the line loss needs Freestyle renders")
            targets = renders.freestyle
        loss = LineLoss(targets, levels=st.pyramid_levels, w_pyramid=st.w_pyramid, w_chamfer=st.w_chamfer,
                        n_target_points=st.chamfer_target_points, chamfer_radius=st.chamfer_radius,
                        seed=cfg.run.seed + stage)
        return loss.to(device), info
    from ..keypoints.maps import keypoint_weight_maps
    from ..losses.semantic import SemanticLoss
    from ..models.lpips import build_lpips

    info["clip_model"] = st.clip_model
    wmaps = None
    if stage == 1 and st.freestyle_targets:
        rgb = (1.0 - renders.freestyle).expand(-1, 3, -1, -1).contiguous()
    elif stage == 1:
        rgb = renders.surface
    else:
        rgb = renders.surface
        if keypoints is not None and st.use_keypoints:
            info["keypoints"] = int(len(keypoints))
            wmaps = keypoint_weight_maps(keypoints, renders.cameras, renders.depth, sigma=st.keypoint_sigma,
                                         base=st.keypoint_base, res=renders.res)
    lp = None
    if st.lpips_weight > 0:
        lp = build_lpips("vgg-random" if mode == "clip-random" else "vgg", weights_dir=cfg.run.weights_dir or None)
    loss = SemanticLoss(choice.encoder, rgb, layer_weights=tuple(st.layer_weights), fc_weight=st.fc_weight,
                        fc_distance=st.fc_distance, num_augs=st.num_augs, weight_maps=wmaps,
                        lpips_weight=st.lpips_weight, lpips_model=lp, seed=cfg.run.seed + stage)
    return loss, info


def optimize(stage: int, ctx: StageContext) -> dict:
    """Stage I (``stage=1``) or stage II (``stage=2``) into ``ctx.out``: the starts and the optimisation (the
    final choice and the polish are stages of their own, :mod:`pipeline.stages.select` and
    :mod:`pipeline.stages.polish`)."""
    from ..geometry.sampling import sample_surface
    from ..models.device import device_label, resolve_device
    from ..optimize.loop import StageInputs, optimize_stage
    from ..raster import stroke_width_px
    from ..render.targets import load_render_set

    cfg = ctx.cfg
    st: StageConfig = cfg.stage1 if stage == 1 else cfg.stage2
    timings = Timings()
    with timings("load"):
        V, F, meta = load_clean_mesh(ctx.inputs["clean"])
        renders = load_render_set(ctx.inputs["render_train"])
        device = resolve_device(cfg.run.device)
        kp, kp_info = stage_keypoints(ctx, meta) if stage == 2 else (None, {"source": "none"})
        prev = ctx.inputs.get("stage1")
        frozen = read_stage_output(prev)[0] if prev is not None and (prev / "curves.json").is_file() else None
        surf = sample_surface(V, F, n=st.init_surface_points, seed=cfg.run.seed + 11 * stage)
    result, ev = None, None
    if not st.enabled or stage_curves(cfg, stage) == 0:
        out_curves = torch.zeros(0, 4, 3)
        info: dict = {"encoder": "none", "skipped": True, "adherence": {}}
    elif st.init == "contours":  # the naive-contours baseline: lifted contours, no optimisation
        from ..evidence.naive import contour_curves
        from ..evidence.stability import read_evidence

        with timings("starts"):
            out_curves, n_points = contour_curves(read_evidence(ctx.inputs["evidence"] / "evidence.npz"))
        info = {"encoder": "none", "init": {"contours_points": n_points, "curves": int(len(out_curves))},
                "adherence": {}}
    else:
        from .sdf import adherence_distance

        if "evidence" in ctx.inputs:
            from ..evidence.stability import read_evidence

            with timings("starts"):
                ev = read_evidence(ctx.inputs["evidence"] / "evidence.npz")
        with timings("loss"):
            loss, info = image_loss(stage, st, cfg, renders, kp, device)
        with timings("starts"):
            if st.init == "keypoints" and kp is not None and len(kp):
                init, info["init"] = keypoint_curves(kp, st.curves_per_keypoint, st.init_sigma,
                                                     cfg.run.seed + 1000 * stage)
            else:
                if st.init == "keypoints":
                    warn("stage II init 'keypoints' without keypoints: furthest-point seeds instead")
                init, info["init"] = initial_curves(stage, st, cfg, surf, frozen, ev, renders)
        with timings("distance"):
            mesh, info["adherence"] = None, {}
            if st.w_adherence > 0:
                mesh, info["adherence"] = adherence_distance(cfg.sdf.backend, V, F, ctx.inputs.get("sdf"), device)
            attraction = None
            if ev is not None and st.w_evidence > 0:
                from ..losses.evidence import EvidenceAttraction

                keep = _evidence_kinds(stage, ev, st)
                attraction = EvidenceAttraction(ev["points"][keep], ev["stability"][keep],
                                                min_stability=st.evidence_min_stability, seed=cfg.run.seed + stage)
        inp = StageInputs(cameras=renders.cameras, loss=loss, init=init, surface_points=surf, mesh=mesh,
                          frozen=frozen, width=stroke_width_px(renders.res, cfg.render.line_width_at_512),
                          evidence=attraction, device=device,
                          guard_lines=None if renders.freestyle is None else renders.freestyle[:, 0])
        result = optimize_stage(inp, st, seed=cfg.run.seed + stage, checkpoint=ctx.checkpoint, signature=ctx.key,
                                progress=ctx.progress, desc=f"stage {'I' * stage}")
        timings["optimize"] = round(result.seconds, 3)
        out_curves = result.curves
    all_curves = out_curves if frozen is None else torch.cat([frozen, out_curves])
    stages = [1] * (0 if frozen is None else len(frozen)) + [stage] * len(out_curves)
    with timings("write"):
        write_curves(ctx.out, all_curves, stages)
    summary = {"stage": stage, "encoder": info.get("encoder"), "encoder_info": info, "init": info.get("init"),
               "n_curves_stage": int(len(out_curves)), "n_curves_total": int(len(all_curves)),
               "device": device_label(device), **info.get("adherence", {}),
               "keypoints": {k: kp_info.get(k) for k in ("source", "count", "feature_kind")}}
    if result is not None:
        summary.update({"best_iter": result.best_iter, "best_val": result.best_val,
                        "iterations": result.iterations,
                        "resumed_from": result.resumed_from,
                        "optimize_seconds": result.seconds, "history": result.history})
    summary["timings"] = timings
    atomic_write_json(ctx.out / "stage.json", summary)
    return {k: v for k, v in summary.items() if k != "history"}


def write_curves(folder: Path, curves: torch.Tensor, stages: list[int]) -> None:
    """``curves.json`` of a curve stage: control points (N, 4, 3) in the normalised frame, the stage of each."""
    atomic_write_json(Path(folder) / "curves.json", {"curves": curves.detach().double().tolist(), "stages": list(stages)})


def stage_keypoints(ctx: StageContext, meta: dict) -> tuple[torch.Tensor | None, dict]:
    """Stage II's keypoints (K, 3) (normalised frame) or None, and their record. The ``--keypoints`` file
    wins over the DetectKeypoints output; ``keypoints.json`` (+ ``keypoints.png``) of the keypoints used
    are written into the stage folder (the result folder copies them)."""
    import shutil

    from .keypoints import KEYPOINTS_FILE, OVERLAY_FILE, read_keypoints

    frame = Frame.from_dict(meta["normalization"])
    det = ctx.inputs.get("keypoints")
    if ctx.keypoints:
        from ..keypoints.files import load_keypoints

        kp = load_keypoints(ctx.keypoints, frame, mesh=ctx.mesh or None)
        pts = kp.double().numpy()
        doc = {"source": "file", "file": str(ctx.keypoints), "feature_kind": "file", "count": int(len(kp)),
               "normalized": pts.tolist(), "points": frame.to_original(pts).tolist()}
        atomic_write_json(ctx.out / KEYPOINTS_FILE, doc)
        if len(kp):
            from ..keypoints.detect import overlay_picture
            from ..render.targets import load_render_set
            from .keypoints import ring_views

            r = load_render_set(ctx.inputs["render_train"])
            if r.surface is not None:
                overlay_picture(r.surface, r.cameras, r.depth, kp, ctx.out / OVERLAY_FILE,
                                views=ring_views(r.cameras, ctx.cfg.keypoints.overlay_views),
                                depth_tol=ctx.cfg.keypoints.depth_tol)
        return kp, doc
    doc = read_keypoints(det)
    if not doc:
        return None, {"source": "none"}
    for name in (KEYPOINTS_FILE, OVERLAY_FILE):
        if (Path(det) / name).is_file():
            shutil.copyfile(Path(det) / name, ctx.out / name)
    return torch.tensor(doc["normalized"], dtype=torch.float32).reshape(-1, 3), doc


def keypoint_curves(keypoints: torch.Tensor, per_keypoint: int, sigma: float, seed: int) -> tuple[torch.Tensor, dict]:
    """The authors' keypoint start: ``per_keypoint`` curves per keypoint, P0 at the keypoint, then the
    Gaussian random walk of step ``sigma``; (K * per_keypoint, 4, 3) and a note."""
    from ..geometry.curves import random_walk_curves

    starts = keypoints.float().repeat_interleave(int(per_keypoint), dim=0)
    gen = torch.Generator().manual_seed(int(seed) + 7919)
    return random_walk_curves(starts, sigma, gen), {"keypoints": int(len(keypoints)), "per_keypoint": int(per_keypoint)}


def _evidence_kinds(stage: int, ev: dict, st: StageConfig):
    """The evidence a stage's curves start on and are drawn to: geometry (kind 0) for stage I and for a stage II
    whose targets are the Freestyle lines alone (a curve started on a texture edge its loss does not see shrinks
    to a dash); any kind for a stage II that also sees the Canny edges (``canny_targets``, or no Freestyle)."""
    import numpy as np

    kind = np.asarray(ev["kind"])
    if stage == 1 or (st.freestyle_targets and not st.canny_targets):
        return kind == 0
    return np.ones(len(kind), dtype=bool)


def initial_curves(stage: int, st: StageConfig, cfg: Config, surf, frozen: torch.Tensor | None,
                   ev: dict | None, renders=None) -> tuple[torch.Tensor, dict]:
    """The stage's initial curves (n, 4, 3) and a note of where they came from.

    ``init = "furthest"``: furthest-point seeds plus the random walk (the paper). ``init = "evidence"``:
    Béziers fitted to chains of stable evidence not yet drawn by the frozen curves, best first; the rest of
    the budget from furthest-point seeds away from every curve placed so far.
    """
    import numpy as np

    from ..geometry.curves import evaluate, init_curves

    seed = cfg.run.seed + 1000 * stage
    if st.init != "evidence" or ev is None:
        n = stage_curves(cfg, stage)
        return init_curves(surf, n, sigma=st.init_sigma, seed=seed, existing=frozen), {"furthest": n}
    from scipy.spatial import cKDTree

    from ..evidence.chains import evidence_curves

    n_budget = stage_curves(cfg, stage)
    keep = _evidence_kinds(stage, ev, st)
    cover = st.init_select == "coverage"
    surf_np = np.asarray(surf, dtype=np.float64)[:: max(1, len(surf) // 4000)] if cover else None
    n_outline = outline_count(cfg, stage)
    outline = outline_curves(renders, n_outline, st.outline_views, seed, frozen, surface=surf_np,
                             cover_cap=st.cover_cap, support_power=st.outline_support, fit_tol=st.outline_fit_tol,
                             max_turn_deg=st.outline_max_turn, smooth=st.outline_smooth,
                             min_length=st.init_min_length) if renders is not None \
        else torch.zeros(0, 4, 3)
    drawn = torch.cat([c.float() for c in (frozen, outline) if c is not None and len(c)] or [torch.zeros(0, 4, 3)])
    if len(drawn):  # evidence that stage I or the outlines already draw is not drawn again
        d, _ = cKDTree(evaluate(drawn.double(), 64).reshape(-1, 3).numpy()).query(ev["points"])
        keep &= d > 0.02
    sub = {k: np.asarray(v)[keep] for k, v in ev.items() if np.ndim(v) >= 1 and len(v) == len(keep)}
    placed = evaluate(drawn.double(), 32).reshape(-1, 3).numpy() if len(drawn) and cover else None
    curves = evidence_curves(sub, n_budget - len(outline), seed=seed, min_weight=st.evidence_min_stability,
                             select=st.init_select, surface=surf_np, placed=placed, cover_cap=st.cover_cap,
                             fit_tol=st.evidence_fit_tol, max_turn_deg=st.evidence_max_turn, smooth=st.evidence_smooth,
                             min_length=st.init_min_length)
    n_ev = int(len(curves))
    curves = torch.cat([outline, curves])
    so_far = torch.cat([c for c in (frozen, curves) if c is not None and len(c)] or [curves])
    rest = n_budget - n_ev - len(outline)
    if rest > 0:
        fill = init_curves(surf, rest, sigma=st.init_sigma, seed=seed, existing=so_far if len(so_far) else None)
        curves = torch.cat([curves, fill])
    note = {"outline": int(len(outline)), "evidence": n_ev, "furthest": rest}
    return curves.float(), note


def _inputs(stage: int):
    base = ("clean", "render_train") + (("stage1",) if stage == 2 else ())

    def inputs(cfg: Config) -> tuple[str, ...]:
        st = cfg.stage1 if stage == 1 else cfg.stage2
        uses = st.enabled and (st.init in ("evidence", "contours") or st.w_evidence > 0)
        sdf = st.enabled and st.w_adherence > 0 and st.init != "contours" and uses_neural_distance(cfg)
        kps = stage == 2 and st.enabled and cfg.keypoints.detect and (st.use_keypoints or st.init == "keypoints")
        return base + (("evidence",) if uses else ()) + (("sdf",) if sdf else ()) + (("keypoints",) if kps else ())
    return inputs


def uses_neural_distance(cfg: Config) -> bool:
    """Whether the adherence distance of this run is the neural SDF (``sdf.backend`` neural, or auto on CUDA):
    only then is FitSDF in the graph (a run with the exact distance fits nothing)."""
    from ..geometry.distance import resolve_backend
    from ..models.device import planned_device

    return resolve_backend(cfg.sdf.backend, planned_device(cfg.run.device)) == "neural"


def read_stage_output(path: Path) -> tuple[torch.Tensor, list[int]]:
    """A stage folder's curves (N, 4, 3) (frozen ones first) and the stage number of each."""
    d = json.loads((Path(path) / "curves.json").read_text())
    return torch.tensor(d["curves"], dtype=torch.float32).reshape(-1, 4, 3), list(d["stages"])


_COMMON = ("stage1.share", "stage1.enabled", "stage2.enabled", "run.seed", "run.weights_dir", "render.line_width_at_512", "run.amp", "sdf.backend")

STAGE1 = Stage(name="stage1", task="StageI", title="stage I", inputs=_inputs(1),
               claims=("stage1.*", "render.canny_sigma", "render.canny_low", "render.canny_high") + _COMMON, externals=("encoder_stage1", "device"), version=7, params=budget_params, params_read=BUDGET_KEYS,
               run=lambda ctx: optimize(1, ctx), checkpointed=True)
STAGE2 = Stage(name="stage2", task="StageII", title="stage II", inputs=_inputs(2),
               # the final choice, the polish and the texture strokes are stages of their own (select.py, polish.py,
               # texture.py) with their keys
               claims=("stage2.*", "!stage2.select_*", "!stage2.polish_*", "!stage2.texture_*", "!stage2.stroke_*", "render.canny_sigma",
                       "render.canny_low", "render.canny_high") + _COMMON,
               externals=("encoder_stage2", "keypoints", "device"), version=20, params=budget_params, params_read=BUDGET_KEYS,
               run=lambda ctx: optimize(2, ctx), checkpointed=True)
