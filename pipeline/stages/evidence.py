"""LineEvidence: the visible line pixels of the training views and their texture edges lifted to 3D with the
depth maps, each point with a stability; writes ``evidence.npz`` and ``evidence.png``. The texture edges (kind 1)
are the Canny edges of the surface renders (the texture strokes lift the albedo's texture lines themselves,
:mod:`.texture`)."""

from __future__ import annotations

import numpy as np

from .registry import Stage, StageContext

__all__ = ["STAGE"]


def run(ctx: StageContext) -> dict:
    from ..evidence.stability import evidence_from_arrays, evidence_picture, write_evidence
    from ..render.targets import canny_ink, load_render_set

    cfg = ctx.cfg
    renders = load_render_set(ctx.inputs["render_train"])
    if renders.freestyle_visible is None or renders.depth is None:
        raise RuntimeError("line evidence needs visible-line Freestyle renders and depth maps")
    cams, depth = renders.cameras, renders.depth.numpy()
    canny, source = None, "none"
    r = cfg.render
    if cfg.evidence.texture and renders.surface is not None:
        canny = canny_ink(renders.surface, sigma=r.canny_sigma, low=r.canny_low, high=r.canny_high).numpy()
        source = "surface"
    ev = evidence_from_arrays(renders.freestyle_visible.numpy(), depth, cams, canny_ink=canny,
                              radius_px=cfg.evidence.radius_px)
    write_evidence(ctx.out / "evidence.npz", ev)
    n = max(1, min(cfg.evidence.picture_views, len(cams)))
    idx = np.linspace(0, len(cams) - 1, n).round().astype(int)
    evidence_picture(ev, [cams[i] for i in idx], ctx.out / "evidence.png", depth=depth[idx])
    kind = np.asarray(ev["kind"])
    st = np.asarray(ev["stability"])
    return {"points": int(len(st)), "geometry": int((kind == 0).sum()), "texture": int((kind == 1).sum()),
            "stable_0.5": int((st >= 0.5).sum()), "texture_source": source,
            "texture_stable_0.5": int(((kind == 1) & (st >= 0.5)).sum())}


STAGE = Stage(name="evidence", task="LineEvidence", title="3D line evidence", inputs=("render_train",),
              claims=("evidence.*", "render.canny_sigma", "render.canny_low", "render.canny_high"),
              externals=(), version=2, run=run)
