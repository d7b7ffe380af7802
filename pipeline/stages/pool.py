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

from ..config.budget import BUDGET_KEYS, budget_params, pool_size
from ..config.schema import Config, StageConfig
from ..evidence.outlines import outline_curves
from .clean import load_work_mesh
from .registry import Stage, StageContext, Timings

__all__ = ["STAGE", "POOL_FILE", "coverage_samples", "pool_allowed", "pool_arrays", "pool_distances",
           "pool_ink_table", "raw_candidates", "read_pool", "shortest_joining", "target_lines"]

POOL_FILE = "pool.npz"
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
    with timings("distances"):  # the final choice's coverage distances of the candidates it may take
        from .clean import load_clean_mesh

        rows, d2 = pool_distances(cfg, load_clean_mesh(ctx.inputs["clean"])[:2], raw, arrays)
        arrays.update({"d2_rows": rows, "d2": d2})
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


def coverage_samples(cfg: Config, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(P, 3) float64: the 20k surface samples of the full cleaned mesh (V, F) the final choice measures coverage on."""
    from ..geometry.sampling import sample_surface

    return np.asarray(sample_surface(V, F, n=20000, seed=cfg.run.seed + 7), dtype=np.float64)


def pool_allowed(cfg: Config, curves: torch.Tensor, loops: np.ndarray) -> np.ndarray:
    """(n,) bool: the candidates the final choice may take: looping in at most ``select_max_loops`` of the views
    and, with the length prior on, no shorter than its ``min_length``."""
    from ..geometry.curves import lengths

    st = cfg.stage2
    allowed = np.asarray(loops) <= st.select_max_loops
    if shortest_joining(st) > 0 and len(curves):
        allowed &= lengths(curves.double(), 32).numpy() >= shortest_joining(st)
    return allowed


def pool_distances(cfg: Config, mesh: tuple[np.ndarray, np.ndarray], raw: dict[str, torch.Tensor],
                   arrays: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The squared coverage distances (:func:`pipeline.optimize.select.surface_distances` to
    :func:`coverage_samples` of the full cleaned ``mesh`` (V, F)) of the pool candidates the final choice may take (:func:`pool_allowed`), made here
    beside stage II: (n,) int64 row of each candidate in the pool's order (-1: not allowed, no row) and the
    (rows, P) float64 distances."""
    from ..optimize.select import surface_distances

    curves = torch.cat([v.float().reshape(-1, 4, 3) for v in raw.values()])
    loops = np.concatenate([arrays[f"{k}_loops"] for k in raw]) if raw else np.zeros(0)
    allowed = pool_allowed(cfg, curves, loops)
    rows = np.full(len(curves), -1, np.int64)
    rows[allowed] = np.arange(int(allowed.sum()))
    if not allowed.any():
        return rows, np.zeros((0, 20000))
    return rows, surface_distances(curves[torch.from_numpy(allowed)], coverage_samples(cfg, *mesh))


def target_lines(cfg: Config, renders) -> torch.Tensor:
    """(V, 1, R, R) the lines the final choice scores on: the training views' Freestyle lines."""
    return renders.freestyle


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
    size = pool_size(cfg)
    raw = {"outline": outline_curves(renders, size, cfg.views.n_azim, cfg.run.seed, None, fit_tol=st.outline_fit_tol,
                                     max_turn_deg=st.outline_max_turn, smooth=st.outline_smooth,
                                     min_length=st.init_min_length),
           "evidence": evidence_curves(ev, size, min_weight=st.evidence_min_stability,
                                       min_length=st.init_min_length).float()}
    if contours:
        from ..evidence.naive import contour_curves

        raw["contours"] = contour_curves(ev)[0].float()
    if chords is not None:
        raw["cover"] = coverage_candidates(*chords)
    if mesh is not None:
        raw["mesh"] = mesh_contour_curves(*mesh, [c.eye for c in renders.cameras], size,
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


def read_pool(folder: Path) -> tuple[dict[str, torch.Tensor], dict[str, tuple[np.ndarray, np.ndarray]], object,
                                     tuple[np.ndarray, np.ndarray]]:
    """``pool.npz`` of a CandidatePool folder: the candidates (n, 4, 3) float32 by source, in the order they were
    made, each source's (turning (n,), loop rate (n,)), the ink table of all of them in that order
    (:func:`pool_ink_table`, an :class:`pipeline.optimize.select.InkTable`) and their coverage distances
    (:func:`pool_distances`: rows (n,), d2 (rows, P))."""
    from ..optimize.ink import InkTable

    with np.load(Path(folder) / POOL_FILE) as d:
        names = [str(s) for s in d["sources"]]
        raw = {k: torch.from_numpy(d[k].astype(np.float32)).reshape(-1, 4, 3) for k in names}
        tangle = {k: (d[f"{k}_turning"], d[f"{k}_loops"]) for k in names}
        n, views, res = (int(x) for x in d["ink_shape"])
        table = InkTable(**{k: d[f"ink_{k}"].astype(bool if k == "on_line" else np.float64 if k == "n_lines"
                                                     else np.int64) for k in _TABLE_DTYPES},
                         n=n, views=views, res=res)
        dist = (d["d2_rows"], d["d2"])
    return raw, tangle, table, dist


def _claims() -> tuple[str, ...]:
    return ("stage2.outline_fit_tol", "stage2.outline_max_turn", "stage2.outline_smooth", "stage2.init_min_length",
            "stage2.evidence_min_stability", "stage2.select_mesh_contours", "stage2.min_length", "stage2.w_length",
            "stage2.coverage_floor_px", "stage2.select_max_loops", "run.seed", "render.line_width_at_512")


def _inputs(cfg: Config) -> tuple[str, ...]:
    return ("clean", "render_train", "evidence")


# version 2: with the candidates' ink table; 3: and the coverage distances of those the final choice may take
STAGE = Stage(name="pool", task="CandidatePool", title="candidate pool", inputs=_inputs, claims=_claims(),
              externals=(), version=3, run=run, params=budget_params, params_read=BUDGET_KEYS)
