"""``viewer.html``: a self-contained interactive viewer of the result (three.js, vendored, inlined).

The page shows the 3D curves (stage I, stage II, its texture strokes, refine in distinct colours, each with a toggle) and the
mesh (the cleaned mesh's render copy, with its texture when there is one); drag rotates, the wheel
zooms. In deformation mode, dragging a control point deforms the mesh live with the top-k skinning
weights of :mod:`pipeline.apps.deform`, exported here (same formula, same ``deform`` settings).
Nothing is loaded from the network: three.js (``vendor/three.module.min.js``), the viewer
(``web/viewer.js``) and the data are all inside the HTML file, so it opens from disk.

Data (the JSON in ``<script id="wir3d-data">``): curves in the normalised frame plus the normalisation,
stages, colours, camera; ``mesh`` with base64 little-endian arrays (float32 vertices (V*3) in the
normalised frame, uint32 faces (F*3), float32 uv (V*2) or null, a JPEG data URL texture or null);
``skin`` with ``k`` and base64 uint32 ``index`` / float32 ``weight`` (V*k) into the curve-major samples.
The page hook ``window.__wir3d`` (``drag``, ``vertices``, ``controlPoint``, ...) drives it from scripts.
"""

from __future__ import annotations

import base64
import html
import io
import json
import re
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from ..checks import check_shape
from ..errors import warn
from ..geometry.frame import Frame
from ..io.atomic import atomic_write_text
from ..mesh.appearance import srgb_decode
from .context import STAGE_COLORS, STAGE_NAMES, TEXTURE_COLOR, TEXTURE_GROUP, TEXTURE_NAME, ExportContext, display_groups

__all__ = ["THREE_JS", "viewer_data", "viewer_html", "write_viewer"]

HERE = Path(__file__).resolve().parent
THREE_JS = HERE / "vendor" / "three.module.min.js"
VIEWER_JS = HERE / "web" / "viewer.js"
TEMPLATE = HERE / "web" / "viewer.html"
#: longest side of the texture embedded in the page (JPEG)
TEXTURE_MAX = 1024


def _b64(a: np.ndarray, dtype: str) -> str:
    return base64.b64encode(np.ascontiguousarray(a, dtype=np.dtype(dtype).newbyteorder("<")).tobytes()).decode()


def _texture_url(path: Path) -> str:
    from PIL import Image

    im = Image.open(path).convert("RGB")
    im.thumbnail((TEXTURE_MAX, TEXTURE_MAX))
    buf = io.BytesIO()
    im.save(buf, format="JPEG", quality=85)
    return "data:image/jpeg;base64," + base64.b64encode(buf.getvalue()).decode()


def viewer_data(curves: torch.Tensor, stages: Sequence[int], frame: Frame, context: ExportContext | None = None,
                title: str = "") -> dict:
    """The page's data (see the module docstring); the mesh and skin only when the context has the
    cleaned mesh."""
    from ..apps.deform import Skinning
    from ..apps.settings import deform_config

    check_shape(curves, ["N", "4", "3"], "curves")
    cfg = context.config if context is not None else None
    st = deform_config(cfg)
    c = curves.detach().double().numpy()
    data: dict = {
        "version": 1, "title": title,
        "normalization": frame.as_dict(),
        "curves": c.tolist(), "stages": [int(s) for s in stages],
        "groups": display_groups(stages, context),
        "stage_names": {**{str(k): v for k, v in STAGE_NAMES.items()}, TEXTURE_GROUP: TEXTURE_NAME},
        "colors": {**{str(k): v for k, v in STAGE_COLORS.items()}, TEXTURE_GROUP: TEXTURE_COLOR},
        "deform": {"tau": st.tau, "top_k": st.top_k, "samples_per_curve": st.samples_per_curve},
        "camera": {"radius": cfg.views.radius if cfg else 2.2, "fov_deg": cfg.views.fov_deg if cfg else 60.0,
                   "elev": cfg.eval.turntable_elev if cfg else 15.0, "azim": 60.0},
        "mesh": None, "skin": None,
    }
    clean = context.folder("clean") if context is not None else None
    npz = clean / "render_mesh.npz" if clean is not None else None
    if npz is None or not npz.is_file():
        if context is not None:
            warn("viewer.html: the cleaned mesh is not in the cache; the viewer shows the curves only")
        return data
    with np.load(npz) as d:
        V = np.asarray(d["vertices"], np.float32)
        F = np.asarray(d["faces"], np.uint32)
        uv = np.asarray(d["uv"], np.float32) if "uv" in d.files else None
        colors = np.asarray(d["colors"], np.float64) if "colors" in d.files else None
    tex = clean / "texture.png"
    data["mesh"] = {"vertices": _b64(V.ravel(), "float32"), "faces": _b64(F.ravel(), "uint32"),
                    "uv": _b64(uv.ravel(), "float32") if uv is not None else None,
                    "texture": _texture_url(tex) if uv is not None and tex.is_file() else None,
                    # per-vertex colours (sRGB in the npz), linear as three.js's vertex colours are
                    "colors": _b64(srgb_decode(colors).astype(np.float32).ravel(), "float32")
                    if colors is not None else None,
                    "n_vertices": int(len(V)), "n_faces": int(len(F))}
    if len(c):
        skin = Skinning.build(V.astype(np.float64), c, st)
        data["skin"] = {"k": int(skin.index.shape[1]), "index": _b64(skin.index.ravel(), "uint32"),
                        "weight": _b64(skin.weight.ravel(), "float32")}
    return data


def viewer_html(data: dict) -> str:
    """The HTML page for ``data`` (three.js and the viewer inlined)."""
    three = THREE_JS.read_text(encoding="utf-8")
    app = VIEWER_JS.read_text(encoding="utf-8")
    for name, src in (("three.js", three), ("viewer.js", app)):
        if "</script" in src.lower():
            raise RuntimeError(f"{name} contains '</script' and cannot be inlined as is")
    # "<\/" is the same JSON string and cannot close the script element
    blob = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    parts = {"__TITLE__": html.escape(data.get("title") or "result"), "__DATA__": blob, "__THREE__": three,
             "__VIEWER__": app}
    return re.sub("|".join(parts), lambda m: parts[m.group(0)], TEMPLATE.read_text(encoding="utf-8"))


def write_viewer(curves: torch.Tensor, stages: Sequence[int], frame: Frame, out_dir: Path,
                 context: ExportContext | None = None) -> Path:
    """The exporter: ``viewer.html`` in ``out_dir``."""
    title = Path(out_dir).resolve().name
    path = Path(out_dir) / "viewer.html"
    atomic_write_text(path, viewer_html(viewer_data(curves, stages, frame, context, title)))
    return path
