"""CandidatePool: the raw candidates of the final choice that do not depend on the optimised curves, built beside
the optimisation (it needs only the training renders and the evidence); writes ``pool.npz``.

The candidates, by source (:func:`raw_candidates`): the lifted outlines of every azimuth of
the middle ring, up to 400 stable-evidence chains and, with ``select_mesh_contours``, up to 400 pieces of the mesh's
contour generators for the training eyes (on a scan's work copy above ``mesh.work_faces``); with each candidate its
mean turning and loop rate on the training views (:func:`pipeline.optimize.select.curve_tangle`) and its ink in
them (the final choice's ink table, :func:`pool_ink_table`). SelectCurves adds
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

__all__ = ["STAGE", "POOL_FILE", "TEXTURE_CLAIMS", "pool_arrays", "pool_ink_table", "raw_candidates", "read_pool", "shortest_joining", "target_lines",
           "texture_targets"]

POOL_FILE = "pool.npz"
#: the keys that decide whether (and with which texture lines) the final choice and the polish see the texture
TEXTURE_CLAIMS = ("stage2.texture_strokes", "stage2.init", "stage2.enabled", "render.texture_*")
#: the ink table's arrays in pool.npz (prefixed ``ink_``), with their stored dtypes
_TABLE_DTYPES = {"cand": np.int32, "view": np.int32, "pix": np.int32, "on_line": bool, "hit_cand": np.int32,
                 "hit_view": np.int32, "hit_pix": np.int32, "n_lines": np.float64}


def run(ctx: StageContext) -> dict:
    from ..evidence.stability import read_evidence
    from ..io.atomic import atomic_write_bytes
    from ..render.targets import load_render_set

    cfg = ctx.cfg
    timings = Timings()
    with timings("load"):
        V, F, _ = load_work_mesh(ctx.inputs["clean"])  # the contours: a scan's work copy (mesh.work_faces)
        renders = load_render_set(ctx.inputs["render_train"])
        ev = read_evidence(ctx.inputs["evidence"] / "evidence.npz")
    with timings("candidates"):
        raw = raw_candidates(cfg, 2, renders, ev, mesh=(V, F) if cfg.stage2.select_mesh_contours else None)
    arrays = pool_arrays(cfg, renders, raw, timings)
    import io

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(ctx.out / POOL_FILE, buf.getvalue())
    return {"candidates": {k: int(len(v)) for k, v in raw.items()}, "timings": timings}


def pool_arrays(cfg: Config, renders, raw: dict[str, torch.Tensor], timings: Timings | None = None
                ) -> dict[str, np.ndarray]:
    """What ``pool.npz`` holds for the candidates ``raw`` (by source): each source's curves, mean turning and loop
    rate on the training views and the ink table of all of them (:func:`pool_ink_table`)."""
    from ..optimize.select import curve_tangle

    t = timings if timings is not None else Timings()
    arrays: dict[str, np.ndarray] = {"sources": np.array(list(raw))}
    with t("tangle"):
        for name, curves in raw.items():
            turning, loops = curve_tangle(curves, renders.cameras) if len(curves) else (np.zeros(0), np.zeros(0))
            arrays.update({name: curves.numpy(), f"{name}_turning": turning, f"{name}_loops": loops})
    with t("ink_table"):  # the final choice's ink of these candidates, made here beside stage II
        table = pool_ink_table(cfg, renders, torch.cat([v.float().reshape(-1, 4, 3) for v in raw.values()]))
        arrays.update({f"ink_{k}": np.asarray(getattr(table, k), dtype=d) for k, d in _TABLE_DTYPES.items()})
        arrays["ink_shape"] = np.array([table.n, table.views, table.res])
    return arrays


def texture_targets(cfg: Config, renders):
    """(V, R, R) float32 texture-line ink of the training views where stage II draws the texture
    (:func:`pipeline.stages.optimize.texture_active`), else None."""
    from ..render.targets import render_texture_lines
    from .optimize import texture_active

    return render_texture_lines(renders, cfg.render) if texture_active(cfg.stage2, renders) else None


def target_lines(cfg: Config, renders) -> torch.Tensor:
    """(V, 1, R, R) the lines the final choice scores on: the training views' Freestyle lines, united with their
    texture lines where stage II draws the texture (:func:`texture_targets`)."""
    from ..render.targets import with_texture_lines

    return with_texture_lines(renders.freestyle, texture_targets(cfg, renders))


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


def pool_ink_table(cfg: Config, renders, curves: torch.Tensor):
    """The final choice's :func:`pipeline.optimize.select.ink_table` of ``curves`` (N, 4, 3): drawn into the training
    views, scored against :func:`target_lines` at ``stage2.coverage_floor_px``."""
    from ..optimize.ink import ink_table
    from ..raster import stroke_width_px

    return ink_table(curves, renders.cameras, target_lines(cfg, renders)[:, 0].numpy(),
                     tol_px=cfg.stage2.coverage_floor_px,
                     width=stroke_width_px(renders.res, cfg.render.line_width_at_512))


def read_pool(folder: Path) -> tuple[dict[str, torch.Tensor], dict[str, tuple[np.ndarray, np.ndarray]], object]:
    """``pool.npz`` of a CandidatePool folder: the candidates (n, 4, 3) float32 by source, in the order they were
    made, each source's (turning (n,), loop rate (n,)) and the ink table of all of them in that order
    (:func:`pool_ink_table`, an :class:`pipeline.optimize.select.InkTable`)."""
    from ..optimize.ink import InkTable

    with np.load(Path(folder) / POOL_FILE) as d:
        names = [str(s) for s in d["sources"]]
        raw = {k: torch.from_numpy(d[k].astype(np.float32)).reshape(-1, 4, 3) for k in names}
        tangle = {k: (d[f"{k}_turning"], d[f"{k}_loops"]) for k in names}
        n, views, res = (int(x) for x in d["ink_shape"])
        table = InkTable(**{k: d[f"ink_{k}"].astype(bool if k == "on_line" else np.float64 if k == "n_lines"
                                                     else np.int64) for k in _TABLE_DTYPES},
                         n=n, views=views, res=res)
    return raw, tangle, table


def _claims() -> tuple[str, ...]:
    return ("stage2.outline_fit_tol", "stage2.outline_max_turn", "stage2.outline_smooth", "stage2.init_min_length",
            "stage2.evidence_min_stability", "stage2.select_mesh_contours", "stage2.min_length", "stage2.w_length",
            "stage2.coverage_floor_px", "run.seed", "render.line_width_at_512") + TEXTURE_CLAIMS


def _inputs(cfg: Config) -> tuple[str, ...]:
    return ("clean", "render_train", "evidence")


# version 2: with the candidates' ink table
STAGE = Stage(name="pool", task="CandidatePool", title="candidate pool", inputs=_inputs, claims=_claims(),
              externals=(), version=2, run=run)
