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

from ..config.schema import Config, StageConfig
from ..errors import warn
from ..evidence.outlines import outline_curves
from ..io.atomic import atomic_write_json
from .clean import load_clean_mesh
from .registry import Stage, StageContext

__all__ = ["STAGE1", "STAGE2", "read_stage_output", "image_loss"]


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
    """Stage I (``stage=1``) or stage II (``stage=2``) into ``ctx.out``."""
    from ..geometry.sampling import sample_surface
    from ..models.device import device_label, resolve_device
    from ..optimize.loop import StageInputs, optimize_stage
    from ..raster import stroke_width_px
    from ..render.targets import load_render_set

    cfg = ctx.cfg
    st: StageConfig = cfg.stage1 if stage == 1 else cfg.stage2
    V, F, meta = load_clean_mesh(ctx.inputs["clean"])
    renders = load_render_set(ctx.inputs["render_train"])
    device = resolve_device(cfg.run.device)
    kp, kp_info = stage_keypoints(ctx, meta) if stage == 2 else (None, {"source": "none"})
    prev = ctx.inputs.get("stage1")
    frozen = read_stage_output(prev)[0] if prev is not None and (prev / "curves.json").is_file() else None
    surf = sample_surface(V, F, n=st.init_surface_points, seed=cfg.run.seed + 11 * stage)
    result, ev = None, None
    if not st.enabled or st.n_curves == 0:
        out_curves = torch.zeros(0, 4, 3)
        info: dict = {"encoder": "none", "skipped": True, "adherence": {}}
    elif st.init == "contours":  # the naive-contours baseline: lifted contours, no optimisation
        from ..evidence.naive import contour_curves
        from ..evidence.stability import read_evidence

        out_curves, n_points = contour_curves(read_evidence(ctx.inputs["evidence"] / "evidence.npz"))
        info = {"encoder": "none", "init": {"contours_points": n_points, "curves": int(len(out_curves))},
                "adherence": {}}
    else:
        from .sdf import adherence_distance

        loss, info = image_loss(stage, st, cfg, renders, kp, device)
        if "evidence" in ctx.inputs:
            from ..evidence.stability import read_evidence

            ev = read_evidence(ctx.inputs["evidence"] / "evidence.npz")
        if st.init == "keypoints" and kp is not None and len(kp):
            init, info["init"] = keypoint_curves(kp, st.curves_per_keypoint, st.init_sigma, cfg.run.seed + 1000 * stage)
        else:
            if st.init == "keypoints":
                warn("stage II init 'keypoints' without keypoints: furthest-point seeds instead")
            init, info["init"] = initial_curves(stage, st, cfg, surf, frozen, ev, renders)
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
                          evidence=attraction, respawn_points=_respawn_pool(stage, st, ev), device=device,
                          guard_lines=None if renders.freestyle is None else renders.freestyle[:, 0])
        result = optimize_stage(inp, st, seed=cfg.run.seed + stage, checkpoint=ctx.checkpoint, signature=ctx.key,
                                progress=ctx.progress, desc=f"stage {'I' * stage}")
        out_curves = result.curves
    all_curves = out_curves if frozen is None else torch.cat([frozen, out_curves])
    stages = [1] * (0 if frozen is None else len(frozen)) + [stage] * len(out_curves)
    selection = None
    if (result is not None and (st.select_lams or st.select_swaps) and ev is not None
            and renders.freestyle is not None and len(all_curves)):
        all_curves, stages, selection = select_final(all_curves, stages, stage, cfg, renders, ev, V, F)
        out_curves = all_curves[[i for i, s_ in enumerate(stages) if s_ == stage]]
    polished = None
    if result is not None and st.polish_steps > 0 and renders.freestyle is not None and len(all_curves):
        from ..optimize.polish import polish, polish_targets

        targets = polish_targets(renders, V, F, width=stroke_width_px(renders.res, cfg.render.line_width_at_512),
                                 seed=cfg.run.seed + 31 * stage)
        all_curves, polished = polish(all_curves, targets, st, seed=cfg.run.seed + 31 * stage)
        out_curves = all_curves[[i for i, s_ in enumerate(stages) if s_ == stage]]
    atomic_write_json(ctx.out / "curves.json", {"curves": all_curves.detach().double().tolist(), "stages": stages})
    summary = {"stage": stage, "encoder": info.get("encoder"), "encoder_info": info, "init": info.get("init"),
               "n_curves_stage": int(len(out_curves)), "n_curves_total": int(len(all_curves)),
               "device": device_label(device), **info.get("adherence", {}),
               "keypoints": {k: kp_info.get(k) for k in ("source", "count", "feature_kind")}}
    if result is not None:
        summary.update({"best_iter": result.best_iter, "best_val": result.best_val,
                        "iterations": result.iterations, "respawned": result.respawned,
                        "resumed_from": result.resumed_from, "optimize_seconds": result.seconds,
                        "history": result.history, "select": selection, "polish": polished})
    atomic_write_json(ctx.out / "stage.json", summary)
    return {k: v for k, v in summary.items() if k != "history"}


def stage_keypoints(ctx: StageContext, meta: dict) -> tuple[torch.Tensor | None, dict]:
    """Stage II's keypoints (K, 3) (normalised frame) or None, and their record. The ``--keypoints`` file
    wins over the DetectKeypoints output; ``keypoints.json`` (+ ``keypoints.png``) of the keypoints used
    are written into the stage folder (the result folder copies them)."""
    import shutil

    from .keypoints import KEYPOINTS_FILE, OVERLAY_FILE, read_keypoints

    norm = meta["normalization"]
    det = ctx.inputs.get("keypoints")
    if ctx.keypoints:
        from ..keypoints.files import load_keypoints

        kp = load_keypoints(ctx.keypoints, norm["center"], norm["scale"], mesh=ctx.mesh or None)
        pts = kp.double().numpy()
        doc = {"source": "file", "file": str(ctx.keypoints), "feature_kind": "file", "count": int(len(kp)),
               "normalized": pts.tolist(),
               "points": (pts * float(norm["scale"]) + torch.tensor(norm["center"]).double().numpy()).tolist()}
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


def _respawn_pool(stage: int, st: StageConfig, ev: dict | None):
    """Stable evidence points (where a respawned curve should restart) or None for the surface samples."""
    if ev is None or st.init != "evidence":
        return None
    import numpy as np

    keep = _evidence_kinds(stage, ev, st) & (np.asarray(ev["stability"]) >= st.evidence_min_stability)
    return np.asarray(ev["points"])[keep] if keep.sum() >= 16 else None


def _evidence_kinds(stage: int, ev: dict, st: StageConfig):
    """The evidence a stage's curves start on and are drawn to: geometry (kind 0) for stage I and for a stage II
    whose targets are the Freestyle lines alone (a curve started on a texture edge its loss does not see shrinks
    to a dash); any kind for a stage II that also sees the Canny edges (``canny_targets``, or no Freestyle)."""
    import numpy as np

    kind = np.asarray(ev["kind"])
    if stage == 1 or (st.freestyle_targets and not st.canny_targets):
        return kind == 0
    return np.ones(len(kind), dtype=bool)


def _shortest_joining(st: StageConfig) -> float:
    """The shortest pool candidate the final choice takes: with the length prior on, its strokes, not dashes."""
    return st.min_length if st.w_length > 0 else 0.0


def raw_candidates(cfg: Config, stage: int, renders, ev: dict, *, contours: bool = False,
                   chords: tuple | None = None, mesh: tuple | None = None) -> dict[str, torch.Tensor]:
    """The raw curves a stage's curves come from, by source: ``outline`` (the lifted outlines of every
    azimuth of the middle ring), ``evidence`` (up to 400 stable-evidence chains), with ``contours``
    ``contours`` (the naive contour chains), with ``chords`` = (surface samples (P, 3), their squared
    distance (P,) to the current curves), ``cover``: surface chords through the worst-covered parts
    (:func:`pipeline.optimize.select.coverage_candidates`) and with ``mesh`` = (V, F), ``mesh``: up to 400
    pieces of the mesh's contour generators for the training eyes
    (:func:`pipeline.evidence.contours.mesh_contour_curves`); each (n, 4, 3) float32."""
    from ..evidence.chains import evidence_curves
    from ..evidence.contours import mesh_contour_curves
    from ..optimize.select import coverage_candidates

    st: StageConfig = cfg.stage1 if stage == 1 else cfg.stage2
    raw = {"outline": outline_curves(renders, 400, cfg.views.n_azim, cfg.run.seed, None, fit_tol=st.outline_fit_tol,
                                     max_turn_deg=st.outline_max_turn, smooth=st.outline_smooth,
                                     min_length=st.init_min_length),
           "evidence": evidence_curves(ev, 400, min_weight=st.evidence_min_stability,
                                       min_length=st.init_min_length).float()}
    if contours:
        from ..evidence.naive import contour_curves

        raw["contours"] = contour_curves(ev)[0].float()
    if chords is not None:
        raw["cover"] = coverage_candidates(*chords)
    if mesh is not None:
        raw["mesh"] = mesh_contour_curves(*mesh, [c.eye for c in renders.cameras], 400,
                                          min_length=max(st.init_min_length, _shortest_joining(st)))
    return raw


def select_final(curves: torch.Tensor, stages: list[int], stage: int, cfg: Config, renders, ev: dict, V, F
                 ) -> tuple[torch.Tensor, list[int], dict]:
    """The final curves, chosen from the pool of ``curves`` (N, 4, 3; ``stages`` their labels) and the
    :func:`raw_candidates` (outlines, stable-evidence chains, with ``select_chords`` chords through the parts
    of the surface the curves cover worst, with ``select_mesh_contours`` the mesh's contour generators) by
    :func:`pipeline.optimize.select.choose` on the training views (coverage on 20k samples of the mesh ``V``,
    ``F``; the naive contours as well cost 40 s and changed nothing measurable on spot and cow): greedy sets
    (``select_lams``), then swaps (``select_swaps``), the chosen set no wigglier on average than
    ``select_max_turning`` (or the optimised curves) and without candidates that loop in more than
    ``select_max_loops`` of the views or, with the length prior on, are shorter than its ``min_length``.
    Returns the kept curves (stage I first), their labels (``stage`` for a raw candidate) and the record of
    the choice."""
    import numpy as np

    from ..geometry.curves import lengths
    from ..geometry.sampling import sample_surface
    from ..optimize.select import choose, curve_tangle, ink_table, surface_distances
    from ..raster import stroke_width_px

    st: StageConfig = cfg.stage1 if stage == 1 else cfg.stage2
    surface = np.asarray(sample_surface(V, F, n=20000, seed=cfg.run.seed + 7), dtype=np.float64)
    d2_own = surface_distances(curves.float(), surface)
    chords = (surface, d2_own.min(axis=0)) if st.select_chords else None
    raw = raw_candidates(cfg, stage, renders, ev, chords=chords, mesh=(V, F) if st.select_mesh_contours else None)
    pool = torch.cat([curves.float(), *raw.values()])
    source = ["stage"] * len(curves) + [k for k, v in raw.items() for _ in range(len(v))]
    table = ink_table(pool, renders.cameras, renders.freestyle[:, 0].numpy(), tol_px=st.coverage_floor_px,
                      width=stroke_width_px(renders.res, cfg.render.line_width_at_512))
    d2 = np.concatenate([d2_own, *(surface_distances(v, surface) for v in raw.values() if len(v))])
    turning, loops = curve_tangle(pool, renders.cameras)
    allowed = loops <= st.select_max_loops
    shortest = _shortest_joining(st)
    if shortest > 0:
        allowed &= lengths(pool.double(), 32).numpy() >= shortest
    chosen, record = choose(table, d2, range(len(curves)), st.select_lams, floor=st.coverage_floor,
                            target=st.coverage_target, turning=turning, max_turning=st.select_max_turning,
                            allowed=allowed, swaps=st.select_swaps, swap_lam=st.select_swap_lam,
                            swap_mu=st.select_swap_mu)
    label = [stages[i] if i < len(curves) else stage for i in range(len(pool))]
    chosen = sorted(chosen, key=lambda i: (label[i], i))
    record["sources"] = {k: sum(source[i] == k for i in chosen) for k in dict.fromkeys(source)}
    record["pool"], record["allowed"] = len(pool), int(allowed.sum())
    record["turning"] = {"optimised": float(turning[: len(curves)].mean()), "final": float(turning[chosen].mean())}
    for sw in record["swaps"]:
        sw["in_source"] = source[sw["in"]]
    return pool[chosen], [label[i] for i in chosen], record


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
        return init_curves(surf, st.n_curves, sigma=st.init_sigma, seed=seed, existing=frozen), {"furthest": st.n_curves}
    from scipy.spatial import cKDTree

    from ..evidence.chains import evidence_curves

    keep = _evidence_kinds(stage, ev, st)
    cover = st.init_select == "coverage"
    surf_np = np.asarray(surf, dtype=np.float64)[:: max(1, len(surf) // 4000)] if cover else None
    n_outline = min(st.outline_curves, st.n_curves)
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
    curves = evidence_curves(sub, st.n_curves - len(outline), seed=seed, min_weight=st.evidence_min_stability,
                             select=st.init_select, surface=surf_np, placed=placed, cover_cap=st.cover_cap,
                             fit_tol=st.evidence_fit_tol, max_turn_deg=st.evidence_max_turn, smooth=st.evidence_smooth,
                             min_length=st.init_min_length)
    n_ev = int(len(curves))
    curves = torch.cat([outline, curves])
    so_far = curves if frozen is None else torch.cat([frozen, curves])
    rest = st.n_curves - n_ev - len(outline)
    if rest > 0:
        fill = init_curves(surf, rest, sigma=st.init_sigma, seed=seed, existing=so_far if len(so_far) else None)
        curves = torch.cat([curves, fill])
    return curves.float(), {"outline": int(len(outline)), "evidence": n_ev, "furthest": rest}


def _inputs(stage: int):
    base = ("clean", "render_train") + (("stage1",) if stage == 2 else ())

    def inputs(cfg: Config) -> tuple[str, ...]:
        st = cfg.stage1 if stage == 1 else cfg.stage2
        uses = st.enabled and (st.init in ("evidence", "contours") or st.w_evidence > 0)
        sdf = st.enabled and st.w_adherence > 0 and st.init != "contours"
        kps = stage == 2 and st.enabled and cfg.keypoints.detect and (st.use_keypoints or st.init == "keypoints")
        return base + (("evidence",) if uses else ()) + (("sdf",) if sdf else ()) + (("keypoints",) if kps else ())
    return inputs


def read_stage_output(path: Path) -> tuple[torch.Tensor, list[int]]:
    """A stage folder's curves (N, 4, 3) (frozen ones first) and the stage number of each."""
    d = json.loads((Path(path) / "curves.json").read_text())
    return torch.tensor(d["curves"], dtype=torch.float32).reshape(-1, 4, 3), list(d["stages"])


_COMMON = ("run.seed", "run.weights_dir", "render.line_width_at_512", "run.amp", "sdf.backend")

STAGE1 = Stage(name="stage1", task="StageI", title="stage I", inputs=_inputs(1),
               claims=("stage1.*", "render.canny_sigma", "render.canny_low", "render.canny_high") + _COMMON, externals=("encoder_stage1", "device"), version=7,
               run=lambda ctx: optimize(1, ctx), checkpointed=True)
STAGE2 = Stage(name="stage2", task="StageII", title="stage II", inputs=_inputs(2),
               claims=("stage2.*", "render.canny_sigma", "render.canny_low", "render.canny_high") + _COMMON,
               externals=("encoder_stage2", "keypoints", "device"), version=17,
               run=lambda ctx: optimize(2, ctx), checkpointed=True)
