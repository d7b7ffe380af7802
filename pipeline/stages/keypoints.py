"""DetectKeypoints: keypoints of the cleaned mesh for stage II (paper supplement "Keypoint Detection").

With CLIP (``run.encoder`` clip, clip-random, or auto with the weights on disk): the training surface renders
are encoded with ``keypoints.clip_model`` (RN50x16), the spatial map ``keypoints.clip_layer`` is
back-projected to the vertices each view sees and averaged over views. Without CLIP (``lines``, or ``auto``
falling back): per-vertex geometric and appearance features (:mod:`pipeline.keypoints.features`; for a mesh
with an appearance the line-evidence feature reads its texture lines, :func:`appearance_evidence`). Then
KMeans with k = ``keypoints.count`` and the vertex nearest each centre (:mod:`pipeline.keypoints.detect`).
Scans above ``mesh.work_faces`` are worked on CleanMesh's decimated work copy (``work_mesh.npz``); each keypoint
is then moved to the nearest vertex of the full mesh, so ``vertex_ids`` and the points always refer to it.

Writes ``keypoints.json`` (normalised and original coordinates, vertex ids, cluster sizes, feature kind)
and ``keypoints.png`` (the keypoints on a few training renders). A ``--keypoints`` file replaces the
detected keypoints in stage II (this stage does not read it, so its key does not depend on it).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import torch

from ..config.schema import Config
from ..errors import warn
from ..geometry.frame import Frame
from ..io.atomic import atomic_write_json
from .clean import load_clean_mesh, load_work_mesh, work_mesh_file
from .registry import Stage, StageContext

__all__ = ["STAGE", "appearance_evidence", "KEYPOINTS_FILE", "OVERLAY_FILE", "read_keypoints", "planned_features", "evenly", "ring_views",
           "to_full_vertices"]

KEYPOINTS_FILE = "keypoints.json"
OVERLAY_FILE = "keypoints.png"


def evenly(n: int, m: int) -> list[int]:
    """``m`` (0 = all) evenly spaced indices of ``range(n)``."""
    if m <= 0 or m >= n:
        return list(range(n))
    return sorted(set(np.linspace(0, n - 1, m).round().astype(int).tolist()))


def ring_views(cameras, n: int) -> list[int]:
    """``n`` views around the shape for pictures: the elevation nearest the median, azimuths evenly spaced."""
    elevs = np.array([c.elev for c in cameras])
    mid = elevs[np.argmin(np.abs(elevs - np.median(elevs)))]
    ring = [i for i, c in enumerate(cameras) if c.elev == mid]
    n = max(1, min(int(n), len(ring)))
    return [ring[(j * len(ring)) // n] for j in range(n)]


def planned_features(cfg: Config) -> str:
    """The encoder mode the keypoint features will use (``clip``, ``clip-random`` or ``lines`` =
    geometric), from a file check only: the value of the external ``encoder_keypoints``."""
    from ..models.encoder import planned_mode

    return planned_mode(cfg.run.encoder, cfg.keypoints.clip_model, weights_dir=cfg.run.weights_dir or None)


def _clip_features(ctx: StageContext, renders, p, vis, device) -> tuple[torch.Tensor | None, str]:
    from ..keypoints.detect import backproject, clip_feature_maps
    from ..models.device import use_amp
    from ..models.encoder import resolve_encoder

    cfg, k = ctx.cfg, ctx.cfg.keypoints
    if cfg.run.encoder == "lines":
        return None, ""
    choice = resolve_encoder(cfg.run.encoder, k.clip_model, weights_dir=cfg.run.weights_dir or None,
                             device=device, seed=cfg.run.seed + 3, half=use_amp(cfg.run.amp, device))
    if choice.encoder is None:  # auto without weights: one line saying what the keypoints use instead
        warn(f"keypoint detection fell back to geometric features: no CLIP weights for {k.clip_model} "
             f"(run.encoder = {cfg.run.encoder})")
        return None, ""
    if choice.warning:
        warn(choice.warning)
    enc = choice.encoder
    if renders.surface is None:
        raise RuntimeError("CLIP keypoint features need the training surface renders")
    views = evenly(len(renders.cameras), k.max_views)
    ctx.log(f"encoding {len(views)} views with {enc.label}")
    feats, _ = backproject(clip_feature_maps(enc, renders.surface, k.clip_layer, views), p, vis)
    return feats, f"{choice.mode} {k.clip_model} {enc.layer_names[k.clip_layer]}"


def appearance_evidence(ev: dict | None, renders, cfg: Config) -> dict | None:
    """The line evidence the weight-free keypoint features read: the evidence stage's, except that for a mesh with an
    appearance (albedo renders) its texture kind (1) is the texture lines of the albedo renders lifted as the texture
    strokes lift them (:func:`pipeline.evidence.stability.texture_evidence`), not the lit surface's Canny (shading)."""
    from ..render.targets import render_texture_lines

    lines = render_texture_lines(renders, cfg.render) if ev is not None and renders.freestyle_visible is not None \
        else None
    if lines is None:
        return ev
    from ..evidence.stability import texture_evidence

    tex = texture_evidence(renders, lines, radius_px=cfg.evidence.radius_px)
    geo, alb = np.asarray(ev["kind"]) == 0, np.asarray(tex["kind"]) == 1
    return {k: np.concatenate([np.asarray(ev[k])[geo], np.asarray(tex[k])[alb]]) for k in ev}


def _geometric(ctx: StageContext, V, F, renders) -> tuple[torch.Tensor, str]:
    from ..keypoints.features import geometric_features

    clean = ctx.inputs["clean"]
    uv = texture = ev = colors = None
    with np.load(work_mesh_file(clean)) as d:
        if "uv" in d.files and (clean / "texture.png").is_file():
            from PIL import Image

            uv, texture = d["uv"], Image.open(clean / "texture.png")
        elif "colors" in d.files:
            colors = d["colors"]
    if "evidence" in ctx.inputs:
        from ..evidence.stability import read_evidence

        ev = appearance_evidence(read_evidence(ctx.inputs["evidence"] / "evidence.npz"), renders, ctx.cfg)
    x, used = geometric_features(V, F, uv=uv, texture=texture, evidence=ev, weights=ctx.cfg.keypoints.geometric_weights,
                                 colors=colors)
    return torch.from_numpy(x), "geometric (" + ", ".join(used) + ")"


def run(ctx: StageContext) -> dict:
    from ..keypoints.detect import cluster_keypoints, overlay_picture, vertex_visibility
    from ..models.device import device_label, resolve_device
    from ..render.targets import load_render_set

    cfg, k = ctx.cfg, ctx.cfg.keypoints
    t0 = time.perf_counter()
    V, F, on_work = load_work_mesh(ctx.inputs["clean"])  # the work copy of a scan, else the full mesh
    renders = load_render_set(ctx.inputs["render_train"])
    device = resolve_device(cfg.run.device)
    p, vis = vertex_visibility(V, renders.cameras, renders.depth, k.depth_tol)
    seen = vis.any(0)
    feats, kind = _clip_features(ctx, renders, p, vis, device)
    if feats is None:
        feats, kind = _geometric(ctx, V, F, renders)
    t_feat = time.perf_counter() - t0
    res = cluster_keypoints(feats, seen, k.count, restarts=k.kmeans_restarts, seed=cfg.run.seed)
    ids = res["vertex_ids"]
    kp = np.asarray(V, dtype=np.float64)[ids]
    n_work = len(V)
    if on_work:  # back to the full mesh: its nearest vertex
        V, _, meta = load_clean_mesh(ctx.inputs["clean"])
        ids, kp = to_full_vertices(kp, V)
    else:
        meta = json.loads((ctx.inputs["clean"] / "mesh_meta.json").read_text())
    original = Frame.from_dict(meta["normalization"]).to_original(kp)
    doc = {"source": "detected", "feature_kind": kind, "count": len(ids), "points": original.tolist(),
           "normalized": kp.tolist(), "vertex_ids": ids, "cluster_sizes": res["cluster_sizes"],
           "seen_vertices": int(seen.sum()), "vertices": int(len(V)), "views": len(renders.cameras),
           "feature_dim": res["feature_dim"], "pca_dim": res["pca_dim"], "device": device_label(device),
           "feature_seconds": round(t_feat, 3), "seconds": round(time.perf_counter() - t0, 3),
           **({"work_vertices": n_work} if on_work else {})}
    if len(ids) < k.count:
        warn(f"only {len(ids)} keypoints: the training views see {int(seen.sum())} vertices (keypoints.count = {k.count})")
    atomic_write_json(ctx.out / KEYPOINTS_FILE, doc)
    if renders.surface is not None:
        overlay_picture(renders.surface, renders.cameras, renders.depth, torch.as_tensor(kp, dtype=torch.float32),
                        ctx.out / OVERLAY_FILE, views=ring_views(renders.cameras, k.overlay_views),
                        depth_tol=k.depth_tol)
    return {k_: doc[k_] for k_ in ("feature_kind", "count", "seen_vertices", "seconds")}


def to_full_vertices(points: np.ndarray, vertices: np.ndarray) -> tuple[list[int], np.ndarray]:
    """The nearest of ``vertices`` (V, 3) to each of ``points`` (K, 3): ``(vertex ids [K], their positions (K, 3))``."""
    from scipy.spatial import cKDTree

    v = np.asarray(vertices, dtype=np.float64)
    _, idx = cKDTree(v).query(np.asarray(points, dtype=np.float64), k=1)
    idx = np.atleast_1d(idx).astype(np.int64)
    return [int(i) for i in idx], v[idx]


def read_keypoints(folder: Path | None) -> dict:
    """``keypoints.json`` of a DetectKeypoints folder, or {} without one."""
    f = None if folder is None else Path(folder) / KEYPOINTS_FILE
    return json.loads(f.read_text()) if f is not None and f.is_file() else {}


def _uses_evidence(cfg: Config) -> bool:
    return any(st.enabled and (st.init in ("evidence", "contours") or st.w_evidence > 0)
               for st in (cfg.stage1, cfg.stage2))


def _inputs(cfg: Config) -> tuple[str, ...]:
    return ("clean", "render_train") + (("evidence",) if _uses_evidence(cfg) else ())


STAGE = Stage(name="keypoints", task="DetectKeypoints", title="detect keypoints", inputs=_inputs,
              claims=("keypoints.*", "run.seed", "run.weights_dir", "run.amp", "render.texture_*", "evidence.radius_px"),
              externals=("device", "encoder_keypoints"), version=3, run=run)
