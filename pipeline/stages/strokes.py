"""FinalStrokes: the final choice of at most N strokes (``run.n_curves``), each earning its place, geometric and
texture strokes competing for the same budget; writes ``curves.json`` (the geometric strokes kept, then the
texture strokes) and ``stage.json``.

The criterion is the one of ``shared/notes/metrics.md`` "Stroke value", on the training views: line F against the
lines a viewer reads there, the Freestyle drawings united, on a mesh with an appearance, with the salient texture
lines (:func:`pipeline.optimize.strokes.choose_strokes`, a local search of prunes, additions and swaps from the
final geometric curves):

1. **salient colour edges**: the surface's colour edges (:func:`pipeline.mesh.colour_edges.texture_edge_points`,
   what ``texture_recall`` counts) whose contrast on the surface is at least ``stage2.texture_min_contrast``
   (:mod:`pipeline.mesh.salience`: patterns, not a gradient's ridges, grain, a photograph's texels or UV seams);
   projected into the training views where the surface shows them, they are the texture lines of the criterion;
2. **texture candidates** (:func:`texture_curves`): the salient edges the geometric curves do not draw, traced into
   chains (no cut at turns), a chain whose ends meet closed into a ring, each fitted by connected cubics split
   where one misses a point by more than ``stage2.evidence_fit_tol``: long strokes, closed rings;
3. **the choice**: a stroke whose leaving out costs at most ``stage2.stroke_min_gain`` leaves; texture candidates
   join or take the places of geometric strokes while F rises, the geometric strokes kept still draw the
   Freestyle lines within ``stage2.texture_max_line_loss`` of the geometric curves' F and the set turns on
   average no more than ``stage2.stroke_max_turning`` (or the geometric curves) and crosses itself in at most
   :data:`MAX_LOOPS` of the views of each elevation ring of :func:`loop_views`: rings and arcs on the pattern turn,
   tangles do not come back; a geometric stroke that loops is also a candidate as its :func:`trimmed_copies`.

A mesh without an appearance (or with ``texture_min_contrast`` above every edge's contrast) gets no texture
candidate: only idle strokes leave (or looping ones give way to their trimmed copies). In the graph only where
``stage2.stroke_choice`` is on (:func:`strokes_active`).
"""

from __future__ import annotations

import numpy as np
import torch

from ..config.schema import Config
from ..io.atomic import atomic_write_json
from .optimize import read_stage_output, write_curves
from .polish import geometric_curves_stage
from .registry import Stage, StageContext, Timings
from .select import optimised

__all__ = ["STAGE", "strokes_active", "final_curves_stage", "CURVE_STAGES", "texture_curves", "salient_edges",
           "read_colour_edges", "texture_target", "DRAW_RADIUS", "EDGES_FILE"]

#: the stages that write a result's curves, in order; the last one in the graph holds the final curves
CURVE_STAGES = ("stage2", "select", "polish", "strokes")
#: a curve draws the colour edge within this distance (normalised frame; the tolerance ``texture_recall`` counts)
DRAW_RADIUS = 0.02
#: a colour-edge point projects into a training view where its depth is within this of the view's depth map
VISIBLE_TOL = 0.03
#: a texture stroke turns by at most this (degrees, its end directions): a ring is four quarter arcs, not two halves
MAX_PIECE_TURN = 140.0
#: the shares of a looping stroke's parameter range a trimmed copy of it may leave out at one end
TRIMS = (0.05, 0.1, 0.15, 0.2, 0.3, 0.4)
#: a texture candidate may cross itself in at most this share of the views of the training band (:func:`loop_views`),
#: and the strokes kept on average too, in every ring of its elevations: a ring piece seen edge-on can project into
#: a loop, at a low level one looping stroke is a large share of the strokes, and its loops gather at some elevations
MAX_LOOPS = 0.021


def loop_views(cfg: Config) -> list:
    """The views in which a stroke's loops are counted: the training views' band of elevations and the same
    distance, twice as dense in elevation and three times in azimuth (cpu: 7 x 48 in place of 3 x 16), so that a
    stroke crossing itself only between two training views is seen to (a loop is a property of the 3D curve and
    the view direction, not of the training set)."""
    from ..geometry.cameras import view_grid

    v = cfg.views
    return view_grid(2 * int(v.n_elev) + 1, 3 * int(v.n_azim), (float(v.elev_min), float(v.elev_max)),
                     float(v.radius), float(v.fov_deg), int(v.res))


def strokes_active(cfg: Config) -> bool:
    """Whether the run makes the final budgeted choice of strokes."""
    return bool(cfg.stage2.stroke_choice) and optimised(cfg)


def final_curves_stage(cfg: Config) -> str:
    """The stage whose ``curves.json`` holds the run's final curves: strokes, polish, select or stage2."""
    return "strokes" if strokes_active(cfg) else geometric_curves_stage(cfg)


def _inputs(cfg: Config) -> tuple[str, ...]:
    return ("clean", "render_train", geometric_curves_stage(cfg))


#: the cleaned mesh's colour-edge points (P, 3) and their contrast (P,), written for the evaluation's texture_recall
EDGES_FILE = "colour_edges.npz"


def salient_edges(clean_dir, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The cleaned mesh's colour-edge points (P, 3) (:func:`pipeline.mesh.colour_edges.texture_edge_points`, what
    ``texture_recall`` counts; (0, 3) without an appearance) and the contrast of each on the surface (P,)."""
    from ..mesh.colour_edges import texture_edge_points
    from ..mesh.salience import edge_contrast, surface_colour_samples
    from .clean import clean_appearance

    V, F, uv, image, colors = clean_appearance(clean_dir)
    points = texture_edge_points(V, F, uv, image, colors)
    if not len(points):
        return points, np.zeros(0)
    samples, rgb = surface_colour_samples(V, F, uv, image, colors, seed=seed)
    return points, edge_contrast(points, samples, rgb)


def read_colour_edges(folder) -> np.ndarray | None:
    """The colour-edge points (P, 3) a FinalStrokes folder wrote, or None where it wrote none."""
    from pathlib import Path

    path = Path(folder) / EDGES_FILE
    if not path.is_file():
        return None
    with np.load(path) as d:
        return d["points"]


def texture_target(points: np.ndarray, renders) -> np.ndarray:
    """(V, R, R) float32 ink: the colour-edge ``points`` (P, 3) projected into each training view where the
    surface shows them (depth within :data:`VISIBLE_TOL` of the view's depth map), one pixel each (the points lie
    0.005 apart, about half a pixel at 224^2)."""
    from ..evidence.lift import camera_arrays, project_np

    _, w2c, focal, res = camera_arrays(renders.cameras)
    depth = renders.depth.numpy()
    out = np.zeros((len(renders.cameras), res, res), np.float32)
    for v in range(len(renders.cameras)):
        uv, d = project_np(np.asarray(points, np.float64), w2c[v], focal, res)
        j, i = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
        inside = (d > 0) & (i >= 0) & (i < res) & (j >= 0) & (j < res)
        i, j, d = i[inside], j[inside], d[inside]
        seen = d <= depth[v][i, j] + VISIBLE_TOL
        out[v, i[seen], j[seen]] = 1.0
    return out


def texture_curves(points: np.ndarray, fit_tol: float, frozen: torch.Tensor | None) -> tuple[torch.Tensor, list]:
    """Texture candidates (k, 4, 3) on the colour-edge ``points`` (P, 3) that the ``frozen`` curves do not draw
    (within :data:`DRAW_RADIUS`), and their chains (``[[indices into the candidates], closed], ...]``).

    The points are traced into chains (:func:`pipeline.evidence.chains.trace_chains` on a 0.01 voxel grid, never
    cut at a turn); a chain whose ends lie within 3 of its median steps of each other is a closed border, closed
    into a ring; each chain is split where one cubic misses a point by more than ``fit_tol``
    (:func:`pipeline.evidence.chains.split_fit`) or turns by more than :data:`MAX_PIECE_TURN` (halved), and every
    piece fitted with its ends pinned, so the pieces of a chain join end to end (a ring's last piece ends where its
    first begins). No shortest length: an eye or a dark
    hoof is a short stroke."""
    from scipy.spatial import cKDTree

    from ..evidence.chains import fit_bezier, split_fit, trace_chains
    from ..geometry.curves import evaluate

    rest = np.asarray(points, np.float64)
    if frozen is not None and len(frozen) and len(rest):
        d, _ = cKDTree(evaluate(frozen.double(), 256).reshape(-1, 3).numpy()).query(rest)
        rest = rest[d > DRAW_RADIUS]
    if len(rest) < 6:
        return torch.zeros(0, 4, 3), []
    chains = trace_chains(rest, np.ones(len(rest)), min_weight=0.5, max_turn_deg=180.0, min_points=3, voxel=0.01)
    out, groups = [], []
    for chain in chains:
        x = rest[chain]
        step = float(np.median(np.linalg.norm(np.diff(x, axis=0), axis=1)))
        closed = len(x) >= 8 and float(np.linalg.norm(x[0] - x[-1])) <= 3.0 * step
        if closed:
            x = np.concatenate([x, x[:1]])
        members = []
        for _ctrl, a, b in split_fit(x, fit_tol=fit_tol, min_points=3, iters=10):
            for lo, hi in _halve_turns(x, a, b):
                out.append(fit_bezier(x[lo:hi]))
                members.append(len(out) - 1)
        groups.append([members, bool(closed)])
    curves = torch.from_numpy(np.stack(out).astype(np.float32)) if out else torch.zeros(0, 4, 3)
    return curves, groups


def _halve_turns(x: np.ndarray, a: int, b: int, max_turn_deg: float = MAX_PIECE_TURN) -> list[tuple[int, int]]:
    """The chain piece ``x[a:b]`` as slices halved (sharing their cut point) until the chord directions of each
    half's first and last thirds turn by at most ``max_turn_deg``."""
    seg = x[a:b]
    k = max(1, len(seg) // 3)
    u, v = seg[k] - seg[0], seg[-1] - seg[-1 - k]
    cos = float(u @ v) / max(float(np.linalg.norm(u) * np.linalg.norm(v)), 1e-12)
    if len(seg) < 7 or np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) <= max_turn_deg:
        return [(a, b)]
    mid = a + (b - a) // 2
    return _halve_turns(x, a, mid + 1, max_turn_deg) + _halve_turns(x, mid, b, max_turn_deg)


def trimmed_copies(curves: torch.Tensor, views: list, looped: np.ndarray | None = None
                   ) -> tuple[torch.Tensor, list[int]]:
    """For each of the ``curves`` (G, 4, 3) that crosses itself in some of the ``views`` (:func:`loop_views`;
    ``looped`` (V, G): :func:`pipeline.optimize.select.curve_loops` per view of those curves there, counted here
    where not given), the longest of its pieces [0, 1 - s] and [s, 1] (s in :data:`TRIMS`) that crosses itself in
    none of those views: (k, 4, 3) geometric candidates (by curve, the end cut before the start cut) and the index
    of the curve each was cut from. A stroke that loops where it is seen edge-on can so give up its looping end
    rather than its place."""
    from ..geometry.curves import sub_curves
    from ..optimize.select import curve_loops

    if looped is None:
        looped = curve_loops(curves, views, per_view=True)
    # (curve, end cut: 1 its end, -1 its start)
    todo = [(int(j), side) for j in np.flatnonzero(looped.any(axis=0)) for side in (1, -1)]
    found = []                                # (curve, end, piece)
    for cut in TRIMS:                         # the shortest cut first; a (curve, end) is done once one is clean
        if not todo:
            break
        j = torch.tensor([c for c, _ in todo])
        a = torch.tensor([cut if side < 0 else 0.0 for _, side in todo], dtype=torch.float64)
        b = torch.tensor([1.0 - cut if side > 0 else 1.0 for _, side in todo], dtype=torch.float64)
        piece = sub_curves(curves[j].double(), a, b).float()
        clean = ~curve_loops(piece, views, per_view=True).any(axis=0)
        found += [(c, side, piece[q]) for q, ((c, side), ok) in enumerate(zip(todo, clean)) if ok]
        todo = [t for t, ok in zip(todo, clean) if not ok]
    found.sort(key=lambda f: (f[0], -f[1]))
    return (torch.stack([f[2] for f in found]) if found else torch.zeros(0, 4, 3)), [f[0] for f in found]


def choose(curves: torch.Tensor, cfg: Config, renders, points: np.ndarray, timings: Timings
           ) -> tuple[torch.Tensor, list[int], dict]:
    """The strokes kept of the geometric ``curves`` (G, 4, 3), their :func:`trimmed_copies` and the texture
    candidates on the salient colour-edge ``points`` (P, 3; none: only idle strokes leave or loops are cut): the kept
    curves (the geometric ones first), for each the index of the geometric curve it is or was cut from (-1: a
    texture stroke) and the record (module docstring)."""
    from ..optimize.ink import ink_table, stroke_footprints
    from ..optimize.select import curve_loops, curve_turning
    from ..optimize.strokes import choose_strokes
    from ..raster import stroke_width_px

    st = cfg.stage2
    lines = renders.freestyle[:, 0].numpy()
    record: dict = {"budget": int(cfg.run.n_curves), "geometric": int(len(curves))}
    views = loop_views(cfg)
    with timings("tangle"):
        looped_geo = curve_loops(curves.float(), views, per_view=True)     # (V, G0): counted once, used twice
        trims, parents = trimmed_copies(curves.float(), views, looped_geo)
    record["trimmed_copies"] = len(trims)
    geometric = torch.cat([curves.float(), trims])
    G = len(geometric)
    cand, groups = torch.zeros(0, 4, 3), []
    if len(points):
        with timings("candidates"):
            cand, groups = texture_curves(points, st.evidence_fit_tol, curves)
        record["candidates"] = int(len(cand))
        record["rings"] = int(sum(closed for _, closed in groups))
    pool = torch.cat([geometric, cand])
    width = stroke_width_px(renders.res, cfg.render.line_width_at_512)
    with timings("ink_table"):  # one rasterisation, two tables: against the criterion's lines and the Freestyle lines
        fp = stroke_footprints(pool, renders.cameras, width=width)
        geo_fp = tuple(a[fp[0] < G] for a in fp)
        geo = ink_table(geometric, renders.cameras, lines, width=width, tol_px=st.coverage_floor_px,
                        footprints=geo_fp)
        union = geo
        if len(cand):
            target = np.maximum(lines, texture_target(points, renders))
            union = ink_table(pool, renders.cameras, target, width=width, tol_px=st.coverage_floor_px, footprints=fp)
    with timings("tangle"):
        turning = curve_turning(pool, renders.cameras)
        # (V, G + T): the copies loop in none of the views (that is how they were cut); the candidates counted here
        looped = np.concatenate([looped_geo, np.zeros((len(views), len(trims)), bool),
                                 curve_loops(cand, views, per_view=True) if len(cand) else
                                 np.zeros((len(views), 0), bool)], axis=1)
        elev = np.array([c.elev for c in views])                     # per ring of the band: the set's bound
        ring_loops = np.stack([looped[elev == e].mean(axis=0) for e in np.unique(elev)], axis=1)
        loops_ok = looped[:, G:].mean(axis=0) <= min(st.select_max_loops, MAX_LOOPS)
        allowed = np.concatenate([np.ones(G, bool), loops_ok])
    with timings("choose"):
        kept, rec = choose_strokes(union, geo, G, int(cfg.run.n_curves), max_loss=st.texture_max_line_loss,
                                   min_gain=st.stroke_min_gain, allowed=allowed, turning=turning,
                                   max_turning=st.stroke_max_turning, loops=ring_loops, max_loops=MAX_LOOPS,
                                   start=range(len(curves)))
    record.update(rec)
    record["removed"] = [j for j in range(len(curves)) if j not in kept]
    record["trimmed"] = [parents[j - len(curves)] for j in kept if len(curves) <= j < G]
    origin = list(range(len(curves))) + parents
    return pool[kept], [origin[j] if j < G else -1 for j in kept], record


def run(ctx: StageContext) -> dict:
    from ..render.targets import load_render_set
    from .render import has_appearance

    cfg = ctx.cfg
    st = cfg.stage2
    timings = Timings()
    prev = geometric_curves_stage(cfg)
    with timings("load"):
        curves, stages = read_stage_output(ctx.inputs[prev])
        renders = load_render_set(ctx.inputs["render_train"])
        textured = has_appearance(ctx.inputs["clean"])
    texture: dict | None = {"stop": "no appearance"}
    points = np.zeros((0, 3))
    if textured:
        import io

        from ..io.atomic import atomic_write_bytes

        with timings("colour_edges"):
            edges, contrast = salient_edges(ctx.inputs["clean"], cfg.run.seed)
            points = edges[contrast >= float(st.texture_min_contrast)]
            buf = io.BytesIO()
            np.savez(buf, points=edges, contrast=contrast)
            atomic_write_bytes(ctx.out / EDGES_FILE, buf.getvalue())
        texture = {"colour_edge_points": int(len(edges)), "salient_points": int(len(points))}
    if not len(curves) or renders.freestyle is None:
        kept, index = curves, list(range(len(curves)))
        record = {"stop": "no curves" if not len(curves) else "no Freestyle renders"}
    else:
        kept, index, record = choose(curves, cfg, renders, points, timings)
    n_geo = sum(j >= 0 for j in index)                           # the geometric strokes come first
    labels = [stages[j] for j in index[:n_geo]] + [2] * (len(index) - n_geo)
    if textured:
        texture.update(added=len(kept) - n_geo, texture_curves=list(range(n_geo, len(kept))))
    with timings("write"):
        write_curves(ctx.out, kept, labels)
    summary = {"n_curves_total": int(len(kept)), "strokes": record, "texture": texture, "timings": timings}
    atomic_write_json(ctx.out / "stage.json", summary)
    return {"n_curves_total": summary["n_curves_total"], "removed": len(record.get("removed", [])),
            "texture_strokes": len(kept) - n_geo, "timings": timings}


STAGE = Stage(name="strokes", task="FinalStrokes", title="final strokes", inputs=_inputs,
              claims=("stage2.stroke_*", "stage2.texture_*", "stage2.evidence_fit_tol", "stage2.coverage_floor_px",
                      "stage2.select_max_loops", "views.*", "run.n_curves", "run.seed", "render.line_width_at_512"),
              externals=(), version=13, run=run)
