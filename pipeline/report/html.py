"""Small HTML helpers shared by the result report and the batch index: self-contained pages.

Every image is embedded as a ``data:`` URI and the style sheet is inline, so a page opens from any folder
with no network. Each page checks itself when it has loaded: every ``<img>`` must be complete with a
natural width above zero; the verdict goes into ``<body data-images="ok|failed" data-image-count=N>`` and
the front of ``document.title`` (``[images ok] ...``), which a headless browser can read back.
"""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path
from typing import Any, Iterable

import numpy as np

__all__ = ["esc", "data_uri", "png_uri", "file_uri", "img", "page", "table", "ink_to_rgb"]

esc = html.escape

_MIME = {".png": "image/png", ".gif": "image/gif", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}

_CSS = """
body { font: 14px/1.45 system-ui, -apple-system, "Segoe UI", sans-serif; margin: 24px auto; max-width: 1180px;
       padding: 0 16px; color: #1d1d1f; background: #fff; }
h1 { font-size: 22px; margin: 0 0 4px; } h2 { font-size: 17px; margin: 28px 0 8px; border-bottom: 1px solid #ddd; }
.sub { color: #555; margin: 0 0 12px; }
table { border-collapse: collapse; margin: 6px 0 12px; font-size: 13px; }
td, th { padding: 3px 6px; border-bottom: 1px solid #eee; text-align: left; vertical-align: top; } th { background: #f5f5f7; font-weight: 600; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
.grid { display: grid; gap: 10px; } figure { margin: 0; } figcaption { font-size: 12px; color: #555; }
figure img { width: 100%; border: 1px solid #ddd; image-rendering: auto; background: #fff; }
.row3 { grid-template-columns: repeat(3, 1fr); } .row2 { grid-template-columns: repeat(2, 1fr); }
.cards { grid-template-columns: repeat(auto-fill, minmax(190px, 1fr)); }
.card { border: 1px solid #ddd; border-radius: 6px; padding: 8px; }
.card img { width: 100%; aspect-ratio: 2 / 1; object-fit: contain; }
.scroll { overflow-x: auto; } .reason { font-size: 12px; color: #777; max-width: 280px; }
.ok { color: #137333; } .rejected { color: #9a6700; } .failed { color: #b3261e; } .pending { color: #555; }
.warn li { color: #9a6700; } pre { background: #f5f5f7; padding: 10px; overflow: auto; font-size: 12px; }
.pair { display: grid; grid-template-columns: 1fr 1fr 1fr; gap: 4px; }
.pair2 { display: grid; grid-template-columns: 1fr 1fr; gap: 4px; }
.pair.five { grid-template-columns: repeat(5, 1fr); } .row1 { grid-template-columns: 1fr; }
a { color: #0b57d0; } .muted { color: #777; }
"""

_CHECK = """
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images), bad = [];
  imgs.forEach(function (im) { if (!(im.complete && im.naturalWidth > 0)) bad.push(im.alt || '?'); });
  var ok = bad.length === 0 && document.body.innerText.trim().length > 0;
  document.body.setAttribute('data-images', ok ? 'ok' : 'failed');
  document.body.setAttribute('data-image-count', String(imgs.length));
  if (bad.length) document.body.setAttribute('data-images-bad', bad.join(', '));
  document.title = '[images ' + (ok ? 'ok' : 'failed') + '] ' + document.title;
});
"""


def data_uri(data: bytes, mime: str) -> str:
    return f"data:{mime};base64," + base64.b64encode(data).decode("ascii")


def file_uri(path: Path) -> str:
    """A file's bytes as a data URI (PNG, GIF or JPEG by extension)."""
    path = Path(path)
    return data_uri(path.read_bytes(), _MIME.get(path.suffix.lower(), "application/octet-stream"))


def png_uri(rgb: np.ndarray, max_side: int | None = None) -> str:
    """(H, W, 3) or (H, W) float in [0, 1] (or uint8) as a PNG data URI, shrunk to ``max_side`` if larger."""
    from PIL import Image

    a = np.asarray(rgb)
    if a.dtype != np.uint8:
        a = (np.clip(a, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    im = Image.fromarray(a)
    if max_side and max(im.size) > max_side:
        im.thumbnail((max_side, max_side), Image.LANCZOS)
    buf = io.BytesIO()
    im.save(buf, format="PNG")  # optimize=True tried every filter: 3x the time for a few % of bytes
    return data_uri(buf.getvalue(), "image/png")


def ink_to_rgb(*layers: tuple[np.ndarray, tuple[float, float, float]]) -> np.ndarray:
    """Ink maps (H, W) in [0, 1] (1 = line) painted on white, each in its colour, later layers on top."""
    h, w = np.asarray(layers[0][0]).shape
    out = np.ones((h, w, 3), dtype=np.float32)
    for ink, colour in layers:
        a = np.clip(np.asarray(ink, dtype=np.float32), 0.0, 1.0)[..., None]
        out = out * (1.0 - a) + a * np.asarray(colour, dtype=np.float32)
    return out


def img(src: str, alt: str, caption: str = "") -> str:
    cap = f"<figcaption>{esc(caption)}</figcaption>" if caption else ""
    return f'<figure><img src="{src}" alt="{esc(alt)}">{cap}</figure>'


def table(head: Iterable[str], rows: Iterable[Iterable[Any]], num_cols: Iterable[int] = ()) -> str:
    """An HTML table; cells are inserted as given (escape text with :func:`esc` first)."""
    nums = set(num_cols)
    h = "".join(f"<th>{c}</th>" for c in head)
    body = "".join("<tr>" + "".join(f'<td class="num">{c}</td>' if i in nums else f"<td>{c}</td>"
                                    for i, c in enumerate(r)) + "</tr>" for r in rows)
    return f"<table><thead><tr>{h}</tr></thead><tbody>{body}</tbody></table>"


def page(title: str, body: str) -> str:
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\"><title>{esc(title)}</title>"
            f"<style>{_CSS}</style></head>\n<body data-images=\"pending\">\n{body}\n"
            f"<script>{_CHECK}</script>\n</body></html>\n")
