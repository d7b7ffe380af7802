"""``report.html`` of one result folder: what a user looks at first.

Sections: novel views (surface render, Freestyle target, the curves: stage I black, stage II red, its texture
strokes purple; for a mesh with
an appearance also the albedo render and its texture lines, :func:`pipeline.render.targets.texture_lines`), stage I
alone against stage I + II, the turntable, the keypoint overlay (when a keypoint file is given), the
training targets, the metrics with their definitions, warnings, encoder and device, wall time per stage and
the resolved config. The images come from the result folder and from the cached stage folders behind it
(:mod:`pipeline.report.folders`); without the cache the page says so and shows what the folder holds.
Self-contained: images are embedded (:mod:`pipeline.report.html`).
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from ..io.atomic import atomic_write_text
from .folders import stage_folders
from .html import esc, file_uri, img, ink_to_rgb, page, png_uri, table
from .metrics import BY_KEY, LINE_NOTE, METRICS, STAGE_ORDER, metric_keys, number
from .summary import fmt

__all__ = ["write_report", "report_html", "NOVEL_VIEWS", "STAGE_VIEWS", "RED"]

#: novel views shown (of the 24 of metrics.md: elevation 5° then 20°, 12 azimuths each)
NOVEL_VIEWS = (0, 4, 8, 14, 18, 22)
#: novel views of the stage I / stage I + II comparison
STAGE_VIEWS = (2, 10, 17)
RED = (0.85, 0.1, 0.1)
_BLACK = (0.0, 0.0, 0.0)
#: stage II's texture strokes (the viewer's purple)
PURPLE = (0.56, 0.27, 0.68)


def _json(p: Path) -> dict:
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def _curves(result_dir: Path) -> tuple[Any, np.ndarray, dict, np.ndarray]:
    """(N, 4, 3) float tensor in the normalised frame, the stage of each curve, the normalisation, and (N,) bool:
    which are texture strokes (curves.json's ``texture``)."""
    import torch

    d = _json(result_dir / "curves.json")
    pts = [c["points"] for c in d.get("curves", [])]
    stages = np.asarray([c.get("stage", 2) for c in d.get("curves", [])], dtype=int)
    t = torch.tensor(pts, dtype=torch.float32).reshape(-1, 4, 3)
    texture = np.asarray([bool(c.get("texture", False)) for c in d.get("curves", [])], dtype=bool)
    return t, stages, d.get("normalization", {}), texture


def _views(folder: Path, ids: tuple[int, ...]) -> tuple[list, list[int]]:
    from ..geometry.cameras import Camera

    cams = [Camera.from_dict(c) for c in _json(folder / "cameras.json").get("cameras", [])]
    keep = [i for i in ids if i < len(cams)] or list(range(min(len(cams), len(ids))))
    return [cams[i] for i in keep], keep


def _png(folder: Path, kind: str, i: int, mode: str) -> np.ndarray | None:
    from PIL import Image

    p = folder / kind / f"{i:04d}.png"
    return np.asarray(Image.open(p).convert(mode), dtype=np.float32) / 255.0 if p.is_file() else None


def _inks(curves, masks: list[np.ndarray], cams: list, width: float) -> list[np.ndarray]:
    """Ink renders (V, R, R) of the curves of each (N,) bool mask (stage I, stage II, its texture strokes)."""
    from ..render.curves import render_curves

    res = cams[0].res
    out = []
    for m in masks:
        sel = curves[np.flatnonzero(m)] if len(curves) else curves
        out.append(render_curves(sel, cams, width_at_512=width)[:, 0].numpy() if len(sel)
                   else np.zeros((len(cams), res, res), np.float32))
    return out


def _texture_pair(novel: Path, i: int, saved: np.ndarray | None) -> list[str]:
    """The albedo render of novel view ``i`` and its texture lines (metrics.md "Texture": ``saved``, those the
    render stage wrote, else found again), or [] without one."""
    from ..render.targets import read_albedo, texture_lines

    p = novel / "albedo" / f"{i:04d}.png"
    if not p.is_file():
        return []
    alb, mask = read_albedo(p)
    lines = saved[i] if saved is not None and i < len(saved) else texture_lines(alb[None], mask[None])[0]
    return [img(png_uri(alb), f"albedo {i}", "albedo (unlit base colour)"),
            img(png_uri(ink_to_rgb((lines.astype(np.float32), _BLACK))), f"texture lines {i}",
                f"texture lines ({int(lines.sum())} px)")]


def _novel_section(curves, stages, novel: Path | None, width: float, notes: list[str],
                   texture: np.ndarray | None = None) -> tuple[str, str]:
    """(novel-view grid, stage comparison) HTML; ``texture`` (N,) bool marks the texture strokes (drawn purple)."""
    if novel is None:
        notes.append("the cached novel-view renders were not found (cache cleared or moved), so the view grids "
                     "are missing; rerun the result's command to bring them back")
        return "<p class=muted>No novel-view renders in the cache.</p>", ""
    from ..render.targets import load_metric_texture_lines

    tex_mask = np.zeros(len(stages), bool) if texture is None or len(texture) != len(stages) else texture
    masks = [stages == 1, (stages == 2) & ~tex_mask, tex_mask]
    caption = "curves (stage I black, stage II red" + (", texture strokes purple)" if tex_mask.any() else ")")
    cams, ids = _views(novel, NOVEL_VIEWS)
    ink1, ink2, ink3 = _inks(curves, masks, cams, width)
    saved = load_metric_texture_lines(novel)
    cells, textured = [], False
    for k, (cam, i) in enumerate(zip(cams, ids)):
        where = f"view {i}: elev {cam.elev:g}°, azim {cam.azim:g}°"
        surf, fs = _png(novel, "surface", i, "RGB"), _png(novel, "freestyle", i, "L")
        row = []
        if surf is not None:
            row.append(img(png_uri(surf), f"surface {i}", f"surface render, {where}"))
        if fs is not None:
            row.append(img(png_uri(fs), f"target {i}", "Freestyle target"))
        row.append(img(png_uri(ink_to_rgb((ink1[k], _BLACK), (ink2[k], RED), (ink3[k], PURPLE))), f"curves {i}",
                       caption))
        tex = _texture_pair(novel, i, saved)
        textured = textured or bool(tex)
        cells.append(f'<div class="pair{" five" if tex else ""}">{"".join(row + tex)}</div>')
    grid = f'<div class="grid {"row1" if textured else "row2"}">{"".join(cells)}</div>'
    cams, ids = _views(novel, STAGE_VIEWS)
    ink1, ink2, ink3 = _inks(curves, masks, cams, width)
    n1, n2 = int((stages == 1).sum()), int((stages == 2).sum())
    rows = []
    for k, (cam, i) in enumerate(zip(cams, ids)):
        both = ink_to_rgb((ink1[k], _BLACK), (ink2[k], RED), (ink3[k], PURPLE))
        rows.append('<div class="pair2">' + img(png_uri(ink_to_rgb((ink1[k], _BLACK))), f"stage I {i}",
                                                 f"stage I alone ({n1} curves), view {i}")
                    + img(png_uri(both), f"stage I+II {i}", f"stage I + II ({n1} + {n2} curves)") + "</div>")
    comp = f'<div class="grid row3">{"".join(rows)}</div>'
    if n1 == 0 or n2 == 0:
        comp = f"<p class=muted>Only stage {'II' if n1 == 0 else 'I'} produced curves in this run.</p>" + comp
    return grid, comp


def _keypoint_section(keypoints: str | Path | None, curves, stages, norm: dict, train: Path | None,
                      sigma: float, notes: list[str]) -> str:
    if not keypoints:
        return ""
    from ..geometry.frame import Frame
    from ..keypoints.files import load_keypoints
    from ..keypoints.maps import keypoint_weight_maps, project_keypoints

    if train is None:
        notes.append("keypoint overlay left out: the cached training renders were not found")
        return ""
    kp = load_keypoints(keypoints, Frame.from_dict({"center": [0, 0, 0], "scale": 1.0, **norm}))
    import torch

    cams, ids = _views(train, (0, len(_json(train / "cameras.json").get("cameras", [])) // 3, 7))
    depth = [np.load(train / "depth" / f"{i:04d}.npy") if (train / "depth" / f"{i:04d}.npy").is_file() else None
             for i in ids]
    depths = torch.from_numpy(np.stack(depth)).float() if all(d is not None for d in depth) else None
    res = cams[0].res
    w = keypoint_weight_maps(kp, cams, depths, sigma=sigma, base=0.0, res=res)[:, 0].numpy()
    p, vis = project_keypoints(kp, cams, depths)
    figs = []
    for k, i in enumerate(ids):
        surf = _png(train, "surface", i, "RGB")
        base = surf if surf is not None else np.ones((res, res, 3), np.float32)
        heat = np.clip(w[k] / max(float(w[k].max()), 1e-6), 0, 1)[..., None]
        rgb = base * (1 - 0.6 * heat) + 0.6 * heat * np.asarray([1.0, 0.55, 0.0])
        for (x, y), v in zip(p[k].numpy(), vis[k].numpy()):
            cx, cy = int(x * res), int(y * res)
            rgb[max(cy - 2, 0):cy + 3, max(cx - 2, 0):cx + 3] = (0.0, 0.3, 1.0) if v else (0.6, 0.6, 0.6)
        figs.append(img(png_uri(rgb), f"keypoints {i}", f"training view {i}: keypoints (blue visible, grey "
                                                           f"hidden) and their eq. 3 weights (orange)"))
    return (f"<h2 id=keypoints>Keypoints</h2><p>{len(kp)} keypoints from <code>{esc(str(keypoints))}</code>.</p>"
            f'<div class="grid row3">{"".join(figs)}</div>')


def _metrics_section(m: dict) -> str:
    keys = metric_keys([m])
    rows = []
    for k in keys:
        d = BY_KEY.get(k)
        arrow = {"lower": "↓ lower", "higher": "↑ higher"}.get(d.better, "") if d else ""
        name = f'<a href="#{d.anchor}">{esc(k)}</a>' if d else esc(k)
        v = m.get(k)
        rows.append([name, fmt(number(v), k) if v is not None else "null", arrow])
    defs = "".join(f'<tr id="{d.anchor}"><td><code>{esc(d.key)}</code></td><td>{esc(d.section)}</td>'
                   f"<td>{esc(d.definition)}</td></tr>" for d in METRICS if d.key in keys)
    note = "".join(f"<p class=muted>{esc(m[k])}</p>" for k in ("perceptual_note", "texture_note", "texture_lines_note")
                   if m.get(k) and (k != "texture_lines_note" or m.get(k) != m.get("texture_note")))
    return (table(["metric", "value", "better"], rows, num_cols=[1]) + note
            + "<h2 id=definitions>Metric definitions</h2><p>Binding text: <code>shared/notes/metrics.md</code>. "
            + f"{esc(LINE_NOTE)}</p>"
            + f"<table><thead><tr><th>metric</th><th>section</th><th>definition</th></tr></thead><tbody>{defs}</tbody></table>")


def report_html(result_dir: Path, folders: dict[str, Path] | None = None, keypoints: str | Path | None = None,
                title: str = "") -> str:
    """The page for ``result_dir`` (a folder written by ``Abstract``)."""
    result_dir = Path(result_dir)
    m = _json(result_dir / "metrics.json")
    cfg_text = (result_dir / "config.toml").read_text() if (result_dir / "config.toml").is_file() else ""
    cfg = tomllib.loads(cfg_text) if cfg_text else {}
    folders = stage_folders(result_dir) if folders is None else folders
    curves, stages, norm, texture = _curves(result_dir)
    width = float(cfg.get("render", {}).get("line_width_at_512", 3.0))
    notes: list[str] = []
    grid, comp = _novel_section(curves, stages, folders.get("render_novel"), width, notes, texture)
    sigma = float(cfg.get("stage2", {}).get("keypoint_sigma", 0.1))
    kp_html = _keypoint_section(keypoints, curves, stages, norm, folders.get("render_train"), sigma, notes)
    mesh = (m.get("mesh") or {}).get("source", "")
    name = title or result_dir.name
    secs = m.get("seconds") or {}
    order = [s for s in STAGE_ORDER if s in secs] + sorted(set(secs) - set(STAGE_ORDER))
    total = sum(v for v in secs.values() if number(v) is not None)
    enc = [["requested", esc(str(m.get("encoder_requested", "")))], ["used", esc(str(m.get("encoder", "")))],
           ["stage I", esc(str(m.get("encoder_stage1", "")))], ["stage II", esc(str(m.get("encoder_stage2", "")))],
           ["device", esc(str(m.get("device", "cpu")))],
           ["torch threads", esc(str(cfg.get("run", {}).get("threads", "?")) + " (0 = cores / luigi workers)")]]
    if m.get("label"):
        enc.append(["label", esc(m["label"])])
    warnings = list(m.get("warnings") or []) + [w for w in m.get("encoder_warnings") or [] if w not in (m.get("warnings") or [])]
    warn_html = ("<ul class=warn>" + "".join(f"<li>{esc(w)}</li>" for w in warnings) + "</ul>") if warnings \
        else "<p class=ok>No warnings.</p>"
    notes_html = "".join(f"<p class=muted>Note: {esc(n)}.</p>" for n in notes)
    turntable = img(file_uri(result_dir / "turntable.gif"), "turntable", "turntable: curves over the surface") \
        if (result_dir / "turntable.gif").is_file() else "<p class=muted>No turntable.gif.</p>"
    sheet = img(file_uri(result_dir / "contact_sheet.png"), "training targets", "training renders (contact sheet)") \
        if (result_dir / "contact_sheet.png").is_file() else ""
    seconds_table = table(["stage", "seconds"], [[esc(s), fmt(number(secs[s]), "seconds")] for s in order]
                          + [["total", f"{total:.1f}"]], num_cols=[1])
    body = f"""
<h1>{esc(name)}</h1>
<p class=sub>{esc(mesh)} · preset <b>{esc(str(m.get('preset', cfg.get('preset', '?'))))}</b> · encoder
<b>{esc(str(m.get('encoder', '?')))}</b> · {m.get('n_curves', len(curves))} curves
({m.get('n_curves_stage1', int((stages == 1).sum()))} stage I + {m.get('n_curves_stage2', int((stages == 2).sum()))} stage II)
· seed {esc(str(m.get('seed', '?')))} · {total:.0f} s of stage time</p>
<p><a href="#metrics">metrics</a> · <a href="#definitions">definitions</a> · <a href="#warnings">warnings</a> ·
<a href="#config">config</a></p>{notes_html}
<h2 id=views>Novel views: target beside curves</h2>{grid}
<h2 id=stages>Stage I alone against stage I + II</h2>{comp}
<h2 id=turntable>Turntable</h2><div class="grid row3">{turntable}{sheet}</div>
{kp_html}
<h2 id=metrics>Metrics</h2>{_metrics_section(m)}
<h2 id=warnings>Warnings</h2>{warn_html}
<h2 id=encoder>Encoder and device</h2>{table(['', ''], enc)}
<h2 id=seconds>Wall seconds per stage</h2>{seconds_table}
<h2 id=config>Resolved config</h2><details open><summary>config.toml</summary><pre>{esc(cfg_text)}</pre></details>
"""
    return page(f"{name} · WIR3D report", body)


def write_report(result_dir: Path, folders: dict[str, Path] | None = None, keypoints: str | Path | None = None,
                 title: str = "") -> Path:
    """Write ``report.html`` into ``result_dir``; ``folders`` (stage name -> cache folder) default to the
    ones found from the folder's run marker. Returns the path."""
    out = Path(result_dir) / "report.html"
    atomic_write_text(out, report_html(Path(result_dir), folders, keypoints, title))
    return out
