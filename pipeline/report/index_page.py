"""``index.html`` of a batch folder: a card per mesh (thumbnail, status, link to its ``report.html``) and the
summary table (key metrics per mesh, mean and median over the meshes that succeeded)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io.atomic import atomic_write_text
from .html import esc, img, ink_to_rgb, page, png_uri, table
from .metrics import BY_KEY
from .summary import KEY_COLUMNS, aggregate, fmt, read_summary

__all__ = ["write_index", "index_html", "thumbnail_uri"]


def thumbnail_uri(result_dir: Path, side: int = 200) -> str | None:
    """A small picture of a result: the curves over the first turntable frame (embedded PNG)."""
    from PIL import Image

    gif = Path(result_dir) / "turntable.gif"
    if not gif.is_file():
        return None
    try:
        with Image.open(gif) as im:
            im.seek(0)
            rgb = np.asarray(im.convert("RGB"), dtype=np.float32) / 255.0
    except OSError:
        return None
    return png_uri(rgb, max_side=side)


def index_html(folder: Path) -> str:
    folder = Path(folder)
    meta, rows = read_summary(folder)
    agg = aggregate(rows)
    cards = []
    for r in rows:
        res = folder / r["result"] if r.get("result") else None
        thumb = thumbnail_uri(res) if res is not None and r["status"] == "ok" else None
        link = f'{esc(r["result"])}/report.html' if res is not None and (res / "report.html").is_file() else ""
        pic = img(thumb, f"thumbnail {r['mesh']}") if thumb else ""
        if not pic:  # a grey placeholder keeps the cards even; it is a real (tiny) image
            pic = img(png_uri(ink_to_rgb((np.full((8, 16), 0.06, np.float32), (0, 0, 0)))), f"no picture {r['mesh']}")
        title = f'<a href="{link}">{esc(r["mesh"])}</a>' if link else esc(r["mesh"])
        reason = f"<div class=muted>{esc(r['reason'])}</div>" if r.get("reason") else ""
        cards.append(f'<div class="card">{pic}<div><b>{title}</b> <span class="{r["status"]}">{r["status"]}</span>'
                     f"</div>{reason}</div>")
    keys = [k for k in KEY_COLUMNS if any(r.get("metrics", {}).get(k) is not None for r in rows)]

    def head(k: str) -> str:
        b = BY_KEY[k].better if k in BY_KEY else ""
        return esc(k) + {"lower": " ↓", "higher": " ↑"}.get(b, "")

    body_rows = []
    for r in rows:
        link = f'<a href="{esc(r["result"])}/report.html">{esc(r["mesh"])}</a>' \
            if r.get("result") and (folder / r["result"] / "report.html").is_file() else esc(r["mesh"])
        why = r.get("reason", "")
        short = why if len(why) <= 70 else why[:67] + "..."  # the whole text is on its card and in the tooltip
        reason = f'<div class="reason" title="{esc(why)}">{esc(short)}</div>' if why else ""
        body_rows.append([link, f'<span class="{r["status"]}">{r["status"]}</span>{reason}',
                          *(fmt(r.get("metrics", {}).get(k), k) for k in keys),
                          fmt(r.get("seconds_total"), "seconds"), fmt(r.get("peak_rss_mb"), "peak_rss_mb")])
    for stat in ("mean", "median"):
        vals = agg[stat]
        body_rows.append([f"<i>{stat}</i>", f"<i>{agg['n_ok']} ok</i>", *(fmt(vals.get(k), k) for k in keys),
                          fmt(vals.get("seconds_total"), "seconds"), fmt(vals.get("peak_rss_mb"), "peak_rss_mb")])
    c = agg["counts"]
    num = list(range(2, 2 + len(keys) + 2))
    title = f"Batch {meta.get('dataset', folder.name)} · preset {meta.get('preset', '?')}"
    files = " · ".join(f'<a href="{n}">{n}</a>' for n in ("summary.md", "summary.csv", "summary.json")
                       if (folder / n).is_file())
    cmd = f"<p class=muted>Command: <code>{esc(meta['command'])}</code></p>" if meta.get("command") else ""
    body = f"""
<h1>{esc(title)}</h1>
<p class=sub>{len(rows)} meshes: <span class=ok>{c['ok']} ok</span>, <span class=rejected>{c['rejected']} rejected</span>,
<span class=failed>{c['failed']} failed</span>, <span class=pending>{c['pending']} pending</span> · {files}</p>{cmd}
<div class="grid cards">{''.join(cards)}</div>
<h2>Summary</h2>
<div class="scroll">{table(['mesh', 'status', *(head(k) for k in keys), 'seconds', 'peak MB'], body_rows, num_cols=num)}</div>
<p class=muted>↓ lower is better, ↑ higher is better (definitions: each report, and <code>shared/notes/metrics.md</code>).
Every metric of every mesh is in summary.csv.</p>
"""
    return page(title, body)


def write_index(folder: Path) -> Path:
    """Write ``index.html`` into the batch ``folder`` (from its ``summary.json``). Returns the path."""
    out = Path(folder) / "index.html"
    atomic_write_text(out, index_html(Path(folder)))
    return out
