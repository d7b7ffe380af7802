"""Texture gallery: a result's curves from four sides over its faded albedo render, the geometric curves black and
the texture strokes red (parts behind the surface lighter), so the pattern the strokes draw can be seen.

    python -m benchmarks.texture_gallery RESULT [RESULT ...] [--out docs/gallery]

Each RESULT is a result folder of ``Abstract`` (its cached stage folders are found from its config and mesh);
writes ``<out>/texture-<mesh>.png`` (four novel views at 20° elevation, azimuths 15°, 105°, 195° and 285°, in a
2 × 2 grid).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

GEOMETRY, TEXTURE = np.array([0.0, 0.0, 0.0]), np.array([0.85, 0.1, 0.1])
AZIMUTHS = (15.0, 105.0, 195.0, 285.0)


def sheet(result: Path, out: Path) -> Path:
    """Write the texture gallery picture of ``result`` into ``out`` and return its path."""
    from PIL import Image, ImageDraw

    from pipeline.apps.result import open_result
    from pipeline.export.turntable import turntable_ink
    from pipeline.geometry.distance import raycasting_scene
    from pipeline.render.targets import load_render_set
    from pipeline.stages.clean import load_clean_mesh

    run = open_result(result)
    novel = load_render_set(run.made_folder("render_novel"))
    V, F, _ = load_clean_mesh(run.made_folder("clean"))
    scene = raycasting_scene(V, F)
    tex = set(((run.metrics.get("stage2") or {}).get("texture_strokes") or {}).get("texture_curves", []))
    curves = run.curves.float()
    is_tex = torch.tensor([i in tex for i in range(len(curves))], dtype=torch.bool)
    views = [min(range(len(novel.cameras)), key=lambda i: abs(novel.cameras[i].elev - 20.0)
                 + abs((novel.cameras[i].azim - a + 180.0) % 360.0 - 180.0)) for a in AZIMUTHS]
    cams = [novel.cameras[i] for i in views]
    w = run.cfg.render.line_width_at_512
    inks = {k: turntable_ink(curves[m], cams, scene, w, 0.35)[:, 0].numpy() if bool(m.any())
            else np.zeros((len(cams), cams[0].res, cams[0].res)) for k, m in (("geo", ~is_tex), ("tex", is_tex))}
    base = novel.albedo if novel.albedo is not None else novel.surface
    tiles = []
    for k, i in enumerate(views):
        img = 0.3 * base[i].permute(1, 2, 0).numpy() + 0.7 if base is not None else np.ones(inks["geo"][k].shape + (3,))
        for key, colour in (("geo", GEOMETRY), ("tex", TEXTURE)):
            a = inks[key][k][..., None]
            img = img * (1 - a) + colour * a
        tile = Image.fromarray((np.clip(img, 0, 1) * 255).astype(np.uint8))
        ImageDraw.Draw(tile).text((6, 4), f"azimuth {novel.cameras[i].azim:.0f}", fill=(90, 90, 90))
        tiles.append(tile)
    size = tiles[0].size
    page = Image.new("RGB", (size[0] * 2, size[1] * 2 + 18), "white")
    for k, t in enumerate(tiles):
        page.paste(t, ((k % 2) * size[0], 18 + (k // 2) * size[1]))
    ImageDraw.Draw(page).text((6, 3), f"{Path(run.mesh).stem}: {len(curves) - len(tex)} geometric curves (black), "
                              f"{len(tex)} texture strokes (red)", fill=(0, 0, 0))
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"texture-{Path(run.mesh).stem}.png"
    page.save(path)
    return path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+")
    ap.add_argument("--out", default="docs/gallery")
    a = ap.parse_args(argv)
    for r in a.results:
        print(sheet(Path(r), Path(a.out)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
