"""RenderViews: Blender renders of the cleaned mesh's render copy for one set of views.

``render_train`` (Freestyle, surface, depth at the training views), ``render_novel`` (the 24 evaluation
views of metrics.md: Freestyle and surface), ``render_turntable`` (surface renders for the GIF). For a mesh with
an appearance (:func:`has_appearance`) the training and novel views also render ``albedo`` (the unlit base
colour: the texture lines of metrics.md), its alpha the visible-surface mask; a mesh
without one renders exactly the kinds it always did.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from ..config.schema import Config
from ..geometry.cameras import Camera, make_camera, novel_views, view_grid
from ..io.atomic import atomic_write_json
from .registry import Stage, StageContext

__all__ = ["TRAIN", "NOVEL", "TURNTABLE", "training_cameras", "novel_cameras", "turntable_cameras", "has_appearance",
           "train_kinds", "novel_kinds"]

#: what a Freestyle / surface render depends on (the Canny settings shape stage-II targets only)
RENDER_CLAIMS = ("render.hidden_lines", "render.line_width_at_512", "render.crease_angle_deg",
                 "render.freestyle_samples", "render.surface_samples")


def training_cameras(cfg: Config) -> list[Camera]:
    v = cfg.views
    return view_grid(v.n_elev, v.n_azim, (v.elev_min, v.elev_max), v.radius, v.fov_deg, v.res)


def novel_cameras(cfg: Config) -> list[Camera]:
    return novel_views(cfg.views.radius, cfg.views.fov_deg, cfg.eval.res)


def turntable_cameras(cfg: Config) -> list[Camera]:
    n = cfg.eval.turntable_views
    return [make_camera(cfg.eval.turntable_elev, 360.0 * i / n, cfg.views.radius, cfg.views.fov_deg,
                        cfg.eval.turntable_res) for i in range(n)]


def has_appearance(clean_dir: Path) -> bool:
    """Whether the cleaned mesh in ``clean_dir`` has a colour of its own: a ``texture.png`` (one texture or an
    atlas) or per-vertex ``colors`` in its render copy."""
    import numpy as np

    if (clean_dir / "texture.png").is_file():
        return True
    with np.load(clean_dir / "render_mesh.npz") as d:
        return "colors" in d.files


def train_kinds(clean_dir: Path) -> tuple[str, ...]:
    """The training views' kinds; ``freestyle_visible``: the visible lines the line-evidence stage lifts to 3D."""
    base = ("freestyle", "surface", "depth", "freestyle_visible")
    return base + (("albedo",) if has_appearance(clean_dir) else ())


def novel_kinds(clean_dir: Path) -> tuple[str, ...]:
    """The novel views' kinds: surface (LPIPS / CLIP^img, the detail targets), freestyle_visible (the visible-line
    metrics); with an appearance albedo (the texture lines; its alpha is their visible-surface mask)."""
    base = ("freestyle", "surface", "freestyle_visible")
    return base + (("albedo",) if has_appearance(clean_dir) else ())


def has_cut_edges(clean_dir: Path) -> bool:
    """Whether the render copy carries edges that CleanMesh's interior removal opened (``cut_edges``)."""
    import numpy as np

    with np.load(Path(clean_dir) / "render_mesh.npz") as d:
        return "cut_edges" in d.files and len(d["cut_edges"]) > 0


def erase_cut_lines(out_dir: Path) -> int:
    """Erase from each ``freestyle/`` line drawing the strokes of the opened edges (``freestyle_cut/``, grown by a
    pixel for their anti-aliased rims) where they are hidden: there they lie inside other parts and are no line of
    the shape (the border Freestyle sees there is the removal's, not the model's). Where the view's visible-line
    drawing (``freestyle_visible/``, rendered beside it) inks the same pixels, the line is one a viewer sees (a
    window frame whose pane was removed, a leg's junction seen from below) and stays: a hidden-line drawing holds
    every visible line. Returns the pixels erased."""
    import numpy as np
    from PIL import Image
    from scipy.ndimage import binary_dilation

    n = 0
    for f in sorted((Path(out_dir) / "freestyle_cut").glob("*.png")):
        cut = binary_dilation(np.asarray(Image.open(f).convert("L")) < 255, iterations=1)
        target = Path(out_dir) / "freestyle" / f.name
        lines = np.asarray(Image.open(target).convert("L")).copy()
        seen = Path(out_dir) / "freestyle_visible" / f.name
        keep = np.asarray(Image.open(seen).convert("L")) if seen.is_file() else np.full_like(lines, 255)
        n += int((cut & (lines < 255) & (keep == 255)).sum())
        lines[cut] = np.maximum(lines[cut], keep[cut])   # what the visible drawing inks there, no more
        Image.fromarray(lines).save(target)
    return n


def render(clean_dir: Path, cameras: list[Camera], cfg: Config, out_dir: Path, kinds: tuple[str, ...],
           threads: int = 0, progress=None, surface_samples: int = 0, min_line_at_512: float = 0.0) -> dict:
    """Blender renders of the cleaned mesh's render copy for ``cameras``; writes ``render_info.json``.
    ``surface_samples`` > 0 replaces ``render.surface_samples``; the line drawings leave out Freestyle chains
    shorter than ``min_line_at_512`` (pixels at 512^2, scaled; 0: none)."""
    from ..raster import stroke_width_px
    from ..render import RenderSettings, render_views

    res = cameras[0].res
    r = cfg.render
    settings = RenderSettings(res=res, line_width_px=stroke_width_px(res, r.line_width_at_512),
                              hidden_lines=r.hidden_lines, crease_angle_deg=r.crease_angle_deg,
                              freestyle_samples=r.freestyle_samples,
                              surface_samples=surface_samples or r.surface_samples,
                              min_line_px=stroke_width_px(res, min_line_at_512) if min_line_at_512 > 0 else 0.0,
                              device=r.device)
    tex = clean_dir / "texture.png"
    cut = "freestyle" in kinds and has_cut_edges(clean_dir)
    t0 = time.perf_counter()
    info = render_views(clean_dir / "render_mesh.npz", cameras, out_dir, settings=settings,
                        texture=tex if tex.is_file() else None, kinds=kinds + (("freestyle_cut",) if cut else ()),
                        threads=threads, progress=progress)
    info = dict(info) if isinstance(info, dict) else {}
    if cut:
        info["cut_pixels_erased"] = erase_cut_lines(out_dir)
    info["kind_seconds"] = info.get("seconds") if isinstance(info.get("seconds"), dict) else {}
    info["seconds"] = time.perf_counter() - t0
    atomic_write_json(out_dir / "render_info.json", info)
    return info


def hidden_layers(clean_dir: Path, cameras: list[Camera], cfg: Config) -> dict:
    """The layers the hidden-line drawings of the training ``cameras`` draw through
    (:func:`pipeline.render.clutter.depth_complexity` of the render copy): ``{"layers", "max", "targets"}`` with
    ``targets`` "hidden lines" or "visible lines" (the mean over the views above ``render.hidden_layers_max``)."""
    import numpy as np

    from ..render.clutter import depth_complexity

    with np.load(Path(clean_dir) / "render_mesh.npz") as d:
        per_view = depth_complexity(d["vertices"], d["faces"], cameras)
    mean, top = float(per_view.mean()), cfg.render.hidden_layers_max
    return {"layers": round(mean, 3), "views_min_max": [round(float(per_view.min()), 3), round(float(per_view.max()), 3)],
            "max": top, "targets": "visible lines" if mean > top else "hidden lines"}


def visible_targets(out_dir: Path, n_views: int) -> None:
    """The training targets where the hidden lines clutter: ``freestyle/`` holds the visible-line drawings
    (``freestyle_visible/``), and ``cameras.json`` says so."""
    import json
    import shutil

    from ..render import make_contact_sheet

    shutil.copytree(out_dir / "freestyle_visible", out_dir / "freestyle")
    meta = json.loads((out_dir / "cameras.json").read_text())
    meta["kinds"] = ["freestyle"] + meta["kinds"]
    meta["freestyle_targets"] = "visible lines (the hidden lines clutter: render.hidden_layers_max)"
    atomic_write_json(out_dir / "cameras.json", meta)
    make_contact_sheet(out_dir, n_views, out_dir / "contact_sheet.png")


#: the speck probe renders the visible lines of this many training views (spread over the grid) with and without the
#: chains shorter than ``render.min_line_at_512``; above :data:`SPECKS_MAX` of their ink in such chains, the training
#: drawings leave them out (the shared scan: 0.45; every other shared mesh at most 0.20, nefertiti's and armadillo's
#: fine lines, which stay)
PROBE_VIEWS, SPECKS_MAX = 8, 1.0 / 3.0


def speck_probe(clean_dir: Path, cameras: list[Camera], cfg: Config, scratch: Path, threads: int = 0) -> dict:
    """The share of the visible-line ink of :data:`PROBE_VIEWS` of the training ``cameras`` that chains shorter than
    ``render.min_line_at_512`` hold (rendered with and without them into ``scratch``, removed after):
    ``{"share", "max", "views", "left_out"}``, ``left_out`` where the share is above :data:`SPECKS_MAX`."""
    import shutil

    import numpy as np
    from PIL import Image

    views = cameras[:: max(1, len(cameras) // PROBE_VIEWS)][:PROBE_VIEWS]
    ink = []
    try:
        for shortest in (0.0, cfg.render.min_line_at_512):
            d = Path(scratch) / f"shortest-{shortest:g}"
            render(clean_dir, views, cfg, d, ("freestyle_visible",), threads=threads, min_line_at_512=shortest)
            ink.append(sum(int((np.asarray(Image.open(f).convert("L")) < 128).sum())
                           for f in sorted((d / "freestyle_visible").glob("*.png"))))
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    share = 1.0 - ink[1] / max(ink[0], 1)
    return {"share": round(share, 4), "max": round(SPECKS_MAX, 4), "views": len(views), "left_out": share > SPECKS_MAX}


def _train(ctx: StageContext) -> dict:
    """The training renders: the hidden-line drawings as targets unless they draw through too many layers (then the
    visible-line drawings, and no hidden-line pass); their drawings leave out chains shorter than
    ``render.min_line_at_512`` where those clutter (:func:`speck_probe`) and a scan's ground border
    (:mod:`pipeline.render.ground_lines`)."""
    from ..errors import warn
    from ..raster import stroke_width_px
    from ..render import make_contact_sheet
    from ..render.ground_lines import erase_ground_borders

    cfg, clean = ctx.cfg, ctx.inputs["clean"]
    cams, kinds, layers = training_cameras(cfg), train_kinds(clean), None
    t0 = time.perf_counter()
    if cfg.render.hidden_lines:
        layers = hidden_layers(clean, cams, cfg)
        if layers["targets"] == "visible lines":
            kinds = tuple(k for k in kinds if k != "freestyle")
            warn(f"{Path(ctx.mesh).name}: its hidden-line drawings draw through {layers['layers']:.1f} surface "
                 f"layers (render.hidden_layers_max = {layers['max']:g}): stage I's targets are the visible-line "
                 f"drawings")
    t_layers = time.perf_counter() - t0
    t0, specks = time.perf_counter(), None
    if cfg.render.min_line_at_512 > 0:
        specks = speck_probe(clean, cams, cfg, ctx.out / "speck_probe", threads=ctx.cores)
        if specks["left_out"]:
            warn(f"{Path(ctx.mesh).name}: chains shorter than {cfg.render.min_line_at_512:g} px (at 512^2) hold "
                 f"{100 * specks['share']:.0f} % of its line drawings' ink (a noisy surface's specks; above "
                 f"{100 * SPECKS_MAX:.0f} %): the training drawings leave them out (render.min_line_at_512)")
    t_specks = time.perf_counter() - t0
    shortest = cfg.render.min_line_at_512 if specks and specks["left_out"] else 0.0
    out = _runner(training_cameras, kinds, shortest=lambda c: shortest)(ctx)
    if specks is not None:
        out["specks"] = specks
        out["timings"]["speck_probe"] = round(t_specks, 3)
    if layers is not None:
        if layers["targets"] == "visible lines":
            visible_targets(ctx.out, len(cams))
        out["hidden_layers"] = layers
        out["timings"] = {"layers": round(t_layers, 3), **out["timings"]}
    t0 = time.perf_counter()
    ground = erase_ground_borders(ctx.out, clean, cams, stroke_width_px(cams[0].res, cfg.render.line_width_at_512))
    if ground is not None:
        warn(f"{Path(ctx.mesh).name}: the {ground['edges']} border edges on its ground (a scan's cut through its "
             f"bench) are left out of the training drawings (pipeline/render/ground_lines.py)")
        make_contact_sheet(ctx.out, len(cams), ctx.out / "contact_sheet.png")
        out["ground_borders"] = ground
        out["timings"]["ground_borders"] = round(time.perf_counter() - t0, 3)
    info = json.loads((ctx.out / "render_info.json").read_text())
    atomic_write_json(ctx.out / "render_info.json", {**info, **({} if layers is None else {"hidden_layers": layers}),
                                                      **({} if specks is None else {"specks": specks}),
                                                      **({} if ground is None else {"ground_borders": ground})})
    return out


def _runner(cameras, kinds, samples=lambda cfg: 0, texture_lines: bool = False, shortest=lambda cfg: 0.0):
    """The run function of a render stage; ``kinds`` is a tuple or a function of the clean folder; with
    ``texture_lines`` the texture lines of the albedo renders (metrics.md's settings) are found here, beside the
    optimisation, not in the evaluation; ``shortest(cfg)``: the shortest chain drawn (pixels at 512^2)."""
    def run(ctx: StageContext) -> dict:
        cams = cameras(ctx.cfg)
        k = kinds(ctx.inputs["clean"]) if callable(kinds) else kinds
        bar = _ProgressBar(ctx, len(cams))
        info = render(ctx.inputs["clean"], cams, ctx.cfg, ctx.out, k, threads=ctx.cores, progress=bar,
                      surface_samples=samples(ctx.cfg), min_line_at_512=shortest(ctx.cfg))
        bar.close()
        timings = {"setup": round(float(info.get("setup_s") or 0.0), 3),
                   **{k: round(v, 3) for k, v in info["kind_seconds"].items()}}
        if texture_lines and "albedo" in k:
            from ..render.targets import write_metric_texture_lines

            t0 = time.perf_counter()
            write_metric_texture_lines(ctx.out)
            timings["texture_lines"] = round(time.perf_counter() - t0, 3)
        return {"views": len(cams), "kinds": list(k), "seconds": info.get("seconds"), "timings": timings}
    return run


class _ProgressBar:
    """Render progress: a tqdm bar on a terminal (silent in logs and pipes) plus the luigi progress."""

    def __init__(self, ctx: StageContext, total: int) -> None:
        from tqdm import tqdm

        self.ctx = ctx
        self.bar = tqdm(total=total, desc="render", unit="image", leave=False, dynamic_ncols=True, disable=None)

    def __call__(self, done: int, total: int) -> None:
        self.bar.total = total
        self.bar.n = done
        self.bar.refresh()
        if self.ctx.progress is not None:
            self.ctx.progress(done, total, {})

    def close(self) -> None:
        self.bar.close()


# version 4: the albedo kind (RGBA: its alpha is the surface mask) for a mesh with an appearance (the kinds follow
# the clean folder, keyed by its key)
# version 5: the opened edges erased; 6: the targets are the visible lines where the hidden lines clutter;
# 7: the opened edges erased only where hidden; 8: chains under render.min_line_at_512 left out, a ground's border
# erased; 9: the short chains left out only where they hold more than SPECKS_MAX of the ink
TRAIN = Stage(name="render_train", task="RenderTrain", title="render training views", inputs=("clean",),
              claims=RENDER_CLAIMS + ("views.*", "render.hidden_layers_max", "render.min_line_at_512"), externals=(),
              version=9, run=_train)
# version 5: the texture lines of the albedo renders (texture_lines.npz) for the evaluation; 7: as TRAIN's
NOVEL = Stage(name="render_novel", task="RenderNovel", title="render novel views", inputs=("clean",),
              claims=RENDER_CLAIMS + ("views.radius", "views.fov_deg", "eval.res"), externals=(), version=7,
              run=_runner(novel_cameras, novel_kinds, texture_lines=True))
TURNTABLE = Stage(name="render_turntable", task="RenderTurntable", title="render turntable", inputs=("clean",),
                  claims=RENDER_CLAIMS + ("views.radius", "views.fov_deg", "eval.turntable_views",
                                          "eval.turntable_res", "eval.turntable_elev", "eval.turntable_samples"),
                  externals=(), version=1,
                  run=_runner(turntable_cameras, ("surface",), lambda cfg: cfg.eval.turntable_samples))
