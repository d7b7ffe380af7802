"""CandidatePool: the raw candidates of the final choice that do not depend on the optimised curves, built beside
the optimisation (it needs only the training renders and the evidence); writes ``pool.npz``.

The candidates, by source (:func:`raw_candidates`): the lifted outlines of every azimuth of
the middle ring, up to 400 stable-evidence chains and, with ``select_mesh_contours``, up to 400 pieces of the mesh's
contour generators for the training eyes (on a scan's work copy above ``mesh.work_faces``); with each candidate its
mean turning and loop rate on the training views (:func:`pipeline.optimize.select.curve_tangle`). SelectCurves adds
the chords through the parts of the surface the optimised curves cover worst, which only it can make. In the graph
only where SelectCurves is.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..config.schema import Config, StageConfig
from ..evidence.outlines import outline_curves
from .clean import load_work_mesh
from .registry import Stage, StageContext, Timings

__all__ = ["STAGE", "POOL_FILE", "raw_candidates", "read_pool", "shortest_joining"]

POOL_FILE = "pool.npz"


def run(ctx: StageContext) -> dict:
    from ..evidence.stability import read_evidence
    from ..io.atomic import atomic_write_bytes
    from ..optimize.select import curve_tangle
    from ..render.targets import load_render_set

    cfg = ctx.cfg
    timings = Timings()
    with timings("load"):
        V, F, _ = load_work_mesh(ctx.inputs["clean"])  # the contours: a scan's work copy (mesh.work_faces)
        renders = load_render_set(ctx.inputs["render_train"])
        ev = read_evidence(ctx.inputs["evidence"] / "evidence.npz")
    with timings("candidates"):
        raw = raw_candidates(cfg, 2, renders, ev, mesh=(V, F) if cfg.stage2.select_mesh_contours else None)
    arrays: dict[str, np.ndarray] = {"sources": np.array(list(raw))}
    with timings("tangle"):
        for name, curves in raw.items():
            turning, loops = curve_tangle(curves, renders.cameras) if len(curves) else (np.zeros(0), np.zeros(0))
            arrays.update({name: curves.numpy(), f"{name}_turning": turning, f"{name}_loops": loops})
    import io

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(ctx.out / POOL_FILE, buf.getvalue())
    return {"candidates": {k: int(len(v)) for k, v in raw.items()}, "timings": timings}


def shortest_joining(st: StageConfig) -> float:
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
                                          min_length=max(st.init_min_length, shortest_joining(st)))
    return raw


def read_pool(folder: Path) -> tuple[dict[str, torch.Tensor], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """``pool.npz`` of a CandidatePool folder: the candidates (n, 4, 3) float32 by source, in the order they were
    made, and each source's (turning (n,), loop rate (n,))."""
    with np.load(Path(folder) / POOL_FILE) as d:
        names = [str(s) for s in d["sources"]]
        raw = {k: torch.from_numpy(d[k].astype(np.float32)).reshape(-1, 4, 3) for k in names}
        tangle = {k: (d[f"{k}_turning"], d[f"{k}_loops"]) for k in names}
    return raw, tangle


def _claims() -> tuple[str, ...]:
    return ("stage2.outline_fit_tol", "stage2.outline_max_turn", "stage2.outline_smooth", "stage2.init_min_length",
            "stage2.evidence_min_stability", "stage2.select_mesh_contours", "stage2.min_length", "stage2.w_length",
            "run.seed", "render.line_width_at_512")


def _inputs(cfg: Config) -> tuple[str, ...]:
    return ("clean", "render_train", "evidence")


STAGE = Stage(name="pool", task="CandidatePool", title="candidate pool", inputs=_inputs, claims=_claims(),
              externals=(), version=1, run=run)
