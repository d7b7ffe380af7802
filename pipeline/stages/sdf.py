"""FitSDF: the neural SDF Phi of the cleaned mesh (:mod:`pipeline.models.sdf`); writes ``sdf.pt`` and
``sdf_meta.json`` (kind, boundary edges after welding, training time, fit error, device).

Signed for a mesh closed once its vertices are welded by position, unsigned (with a warning) otherwise.
Stage I / II read the model when ``sdf.backend`` resolves to ``neural`` (:func:`adherence_distance`).
"""

from __future__ import annotations

from pathlib import Path

from ..errors import warn
from ..io.atomic import atomic_write_json
from .clean import load_clean_mesh
from .registry import Stage, StageContext

__all__ = ["STAGE", "adherence_distance", "read_sdf_meta", "SDF_FILE", "SDF_META"]

SDF_FILE = "sdf.pt"
SDF_META = "sdf_meta.json"


def run(ctx: StageContext) -> dict:
    from ..geometry.distance import MeshDistance
    from ..models.device import resolve_device
    from ..models.sdf import fit_sdf, save_sdf

    cfg, s = ctx.cfg, ctx.cfg.sdf
    V, F, _ = load_clean_mesh(ctx.inputs["clean"])
    device = resolve_device(cfg.run.device)
    exact = MeshDistance(V, F)
    kind, counts = exact.kind, exact.kind_info
    if kind == "unsigned":
        warn(f"unsigned distance for an open mesh: {counts['boundary_edges']} boundary and "
             f"{counts['non_manifold_edges']} non-manifold edges after welding vertices by position")
    ctx.log(f"fitting the {kind} SDF on {device.type}")

    def progress(done: int, total: int, loss: float) -> None:
        if ctx.progress is not None:
            ctx.progress(done, total, {"total": loss})

    model, meta = fit_sdf(V, F, exact, n_features=s.n_features, scale=s.feature_scale, hidden=s.hidden,
                          layers=s.layers, steps=s.steps, batch=s.batch, lr=s.lr, train_points=s.train_points,
                          near_sigmas=tuple(s.near_sigmas), uniform_fraction=s.uniform_fraction,
                          eval_points=s.eval_points, eval_band=s.eval_band, seed=cfg.run.seed, device=device,
                          progress=progress)
    meta.update(counts)
    meta["threads"] = ctx.threads
    save_sdf(ctx.out / SDF_FILE, model, meta)
    atomic_write_json(ctx.out / SDF_META, meta)
    return {k: meta[k] for k in ("kind", "fit_error", "seconds", "train_seconds", "device", "boundary_edges")}


def read_sdf_meta(folder: Path | None) -> dict:
    """``sdf_meta.json`` of a FitSDF folder, or {} without one."""
    import json

    p = None if folder is None else Path(folder) / SDF_META
    return json.loads(p.read_text()) if p is not None and p.is_file() else {}


def adherence_distance(backend: str, vertices, faces, sdf_folder: Path | None, device) -> tuple[object, dict]:
    """The adherence distance of an optimisation stage and what it is: ``(distance, info)``.

    ``backend`` (``sdf.backend``) auto -> exact on the CPU, neural on CUDA. Neural without a FitSDF folder
    falls back to exact with a warning. ``info``: sdf_backend, sdf_kind, sdf_fit_error (None for exact).
    """
    from ..geometry.distance import MeshDistance, NeuralDistance, resolve_backend

    used = resolve_backend(backend, device)
    meta = read_sdf_meta(sdf_folder)
    if used == "neural" and not meta:
        warn("sdf.backend asks for the neural SDF but no FitSDF output is there; using the exact distance")
        used = "exact"
    info = {"sdf_backend": used, "sdf_kind": meta.get("kind"), "sdf_fit_error": meta.get("fit_error")}
    if used == "neural":
        from ..models.sdf import load_sdf

        return NeuralDistance(load_sdf(Path(sdf_folder) / SDF_FILE, device)), info
    return MeshDistance(vertices, faces), info


#: every [sdf] key except the backend (which only the optimisation stages use)
SDF_CLAIMS = ("sdf.n_features", "sdf.feature_scale", "sdf.hidden", "sdf.layers", "sdf.steps", "sdf.batch", "sdf.lr",
              "sdf.train_points", "sdf.near_sigmas", "sdf.uniform_fraction", "sdf.eval_points", "sdf.eval_band",
              "run.seed")

STAGE = Stage(name="sdf", task="FitSDF", title="fit the neural SDF", inputs=("clean",), claims=SDF_CLAIMS,
              externals=("device",), version=1, run=run)
