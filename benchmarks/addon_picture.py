"""The README's picture of the Blender add-on: a Blender render of a result imported by the add-on, beside the
add-on's panel as its ``draw()`` lays it out, drawn by Blender too.

    python -m benchmarks.addon_picture RESULT [--mesh MESH] [--out docs/images/using/blender-addon.png]

bpy (as a Python module) runs only in the background, where Blender draws no user interface
(``bpy.ops.screen.screenshot`` fails its poll; the ``gpu`` module says "GPU functions for drawing are not
available in background mode"), so no screenshot of the real panel can be taken here. Instead, in one headless
bpy process, this script

1. registers ``wir3d_blender``, imports MESH (default: the mesh the result was made from) with Blender's
   default OBJ axes and runs ``bpy.ops.wir3d.import_result`` on RESULT, then renders that scene with
   Workbench (object colours: the strokes in their kinds' colours on a grey mesh);
2. calls the real ``WIR3D_PT_main.draw`` with a layout that records its calls (labels; properties with their
   RNA names and the scene's current values; operators with their ``bl_label``), lays the records out in
   Blender's row grid (20 px rows at UI scale 1, property split at 40 %) in the dark theme's colours, builds
   that as text objects and planes and renders it with Workbench (flat, orthographic). Icons are left out.

The two renders are put side by side (PIL).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
_BOOTSTRAP = "import bpy, runpy, sys; sys.argv = sys.argv[1:]; runpy.run_path(sys.argv[0], run_name='__main__')"

#: UI scale of the drawn panel (Blender rows are 20 px high at scale 1)
SCALE = 2.0
#: Blender's default (dark) theme, sRGB
THEME = {"region": "#303030", "panel": "#3d3d3d", "header": "#333333", "text": "#e6e6e6", "label": "#c4c4c4",
         "text_field": "#1d1d1d", "number": "#2b2b2b", "menu": "#282828", "button": "#545454", "box": "#333333",
         "disabled": "#8a8a8a", "tab": "#454545"}


class _Recorder:
    """A stand-in for ``bpy.types.UILayout`` that records what a panel's ``draw()`` asks for."""

    def __init__(self, kind: str = "layout") -> None:
        self.kind, self.items = kind, []
        self.use_property_split = self.use_property_decorate = False
        self.enabled, self.scale_y = True, 1.0

    def _sub(self, kind: str) -> "_Recorder":
        r = _Recorder(kind)
        r.use_property_split = self.use_property_split
        self.items.append(r)
        return r

    def column(self, **_kw):
        return self._sub("column")

    def row(self, **_kw):
        return self._sub("row")

    def box(self):
        return self._sub("box")

    def separator(self, **_kw):
        self.items.append({"type": "separator"})

    def label(self, text: str = "", icon: str = "NONE", **_kw):
        self.items.append({"type": "label", "text": text})

    def prop(self, data, name: str, text: str | None = None, **_kw):
        rna = data.bl_rna.properties[name]
        value = getattr(data, name)
        if rna.type == "ENUM":
            value = next(i.name for i in rna.enum_items if i.identifier == value)
        self.items.append({"type": "prop", "text": rna.name if text is None else text, "rna": rna.type,
                           "subtype": rna.subtype, "value": str(value), "split": self.use_property_split})

    def operator(self, idname: str, text: str | None = None, **_kw):
        import bpy

        mod, name = idname.split(".")
        label = getattr(getattr(bpy.ops, mod), name).get_rna_type().name
        self.items.append({"type": "operator", "text": label if text is None else text})


def _rows(layout: _Recorder, enabled: bool = True, scale_y: float = 1.0, box: bool = False) -> list[dict]:
    """The records of ``layout`` as rows, top to bottom: each ``{"items": [...], "enabled", "scale_y", "box"}``."""
    rows: list[dict] = []
    for it in layout.items:
        if isinstance(it, _Recorder):
            en, sy = enabled and it.enabled, scale_y * it.scale_y
            if it.kind == "row":
                flat = [x for x in it.items if isinstance(x, dict)]
                rows.append({"items": flat, "enabled": en, "scale_y": sy, "box": box or it.kind == "box"})
            else:
                rows += _rows(it, en, sy, box or it.kind == "box")
        else:
            rows.append({"items": [it], "enabled": enabled, "scale_y": scale_y, "box": box})
    return rows


def _rgba(hex_color: str, srgb_to_linear: bool = True) -> tuple[float, float, float, float]:
    c = [int(hex_color.lstrip("#")[i:i + 2], 16) / 255.0 for i in (0, 2, 4)]
    if srgb_to_linear:
        c = [x / 12.92 if x <= 0.04045 else ((x + 0.055) / 1.055) ** 2.4 for x in c]
    return (c[0], c[1], c[2], 1.0)


def _panel_scene(rows: list[dict], width: int, title: str, tab: str) -> tuple[int, object]:
    """Text objects and planes of the panel in a new scene (1 unit = 1 px, y up); returns (height, scene)."""
    import bpy

    sc = bpy.data.scenes.new("panel")
    unit, pad = 20 * SCALE, 8 * SCALE
    tab_w = 22 * SCALE
    inner = width - tab_w
    mat_cache: dict = {}

    def rect(x, y, w, h, colour):
        me = bpy.data.meshes.new("rect")
        me.from_pydata([(x, -y, 0), (x + w, -y, 0), (x + w, -y - h, 0), (x, -y - h, 0)], [], [(0, 1, 2, 3)])
        ob = bpy.data.objects.new("rect", me)
        ob.color = _rgba(colour)
        sc.collection.objects.link(ob)
        return ob

    def triangle(x, y, r, direction, colour):  # a widget arrow: "down", "left" or "right", centred at (x, y)
        pts = {"down": [(-r, 0.5 * r), (r, 0.5 * r), (0, -0.6 * r)], "left": [(0.5 * r, r), (0.5 * r, -r), (-0.6 * r, 0)],
               "right": [(-0.5 * r, r), (-0.5 * r, -r), (0.6 * r, 0)]}[direction]
        me = bpy.data.meshes.new("arrow")
        me.from_pydata([(x + a, -y + b, 0) for a, b in pts], [], [(0, 1, 2)])
        ob = bpy.data.objects.new("arrow", me)
        ob.color = _rgba(colour)
        ob.location.z = 0.1
        sc.collection.objects.link(ob)

    def text(s, x, y, colour, align="LEFT", size=11.0, z=0.1, rot=0.0):
        cu = bpy.data.curves.new("text", "FONT")
        cu.body, cu.size, cu.align_x, cu.align_y = s, size * SCALE, align, "CENTER"
        ob = bpy.data.objects.new("text", cu)
        ob.location = (x, -y, z)
        ob.rotation_euler = (0, 0, rot)
        ob.color = _rgba(colour)
        sc.collection.objects.link(ob)
        return ob

    y = 0.0
    header = 26 * SCALE
    rect(0, y, inner, header, THEME["header"]).location.z = 0.02
    triangle(pad + 5 * SCALE, y + header / 2, 4 * SCALE, "down", THEME["text"])
    text(title, pad + 16 * SCALE, y + header / 2, THEME["text"], size=11.5)
    y += header + 4 * SCALE
    top = y
    for row in rows:
        h = unit * row["scale_y"]
        x0, x1 = pad, inner - pad
        n = len(row["items"])
        gap = 2 * SCALE
        w = (x1 - x0 - gap * (n - 1)) / max(n, 1)
        for k, it in enumerate(row["items"]):
            bx = x0 + k * (w + gap)
            cy = y + h / 2
            fg = THEME["text"] if row["enabled"] else THEME["disabled"]
            kind = it["type"]
            if kind == "label":
                text(it["text"], bx + 4 * SCALE, cy, fg)
            elif kind == "operator":
                rect(bx, y + 1, w, h - 2, THEME["button"]).location.z = 0.05
                text(it["text"], bx + w / 2, cy, fg, align="CENTER")
            elif kind == "prop":
                split = bx + 0.4 * w if it["split"] else bx
                if it["split"]:
                    text(it["text"], split - 6 * SCALE, cy, THEME["label"], align="RIGHT")
                fx, fw = split, bx + w - split
                if it["rna"] == "ENUM":
                    rect(fx, y + 1, fw, h - 2, THEME["menu"]).location.z = 0.05
                    text(it["value"], fx + 6 * SCALE, cy, fg)
                    triangle(fx + fw - 10 * SCALE, cy, 3.5 * SCALE, "down", THEME["label"])
                elif it["rna"] in ("INT", "FLOAT"):
                    rect(fx, y + 1, fw, h - 2, THEME["number"]).location.z = 0.05
                    text(it["value"], fx + fw / 2, cy, fg, align="CENTER")
                    triangle(fx + 8 * SCALE, cy, 3.5 * SCALE, "left", THEME["label"])
                    triangle(fx + fw - 8 * SCALE, cy, 3.5 * SCALE, "right", THEME["label"])
                else:
                    rect(fx, y + 1, fw, h - 2, THEME["text_field"]).location.z = 0.05
                    text(it["value"], fx + 6 * SCALE, cy, fg)
        y += h + 3 * SCALE
    height = int(y + pad)
    rect(0, top - 2 * SCALE, inner, height - top + 2 * SCALE, THEME["panel"]).location.z = 0.0
    rect(inner, 0, tab_w, 90 * SCALE, THEME["tab"]).location.z = 0.02
    text(tab, inner + tab_w / 2, 45 * SCALE, THEME["text"], align="CENTER", rot=-1.5707963)
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    cam.data.type, cam.data.ortho_scale = "ORTHO", float(max(width, height))
    cam.data.sensor_fit = "AUTO"
    cam.location = (width / 2, -height / 2, 10)
    sc.collection.objects.link(cam)
    sc.camera = cam
    _workbench(sc, width, height, THEME["region"], flat=True)
    return height, sc


def _workbench(sc, w: int, h: int, background: str, flat: bool) -> None:
    import bpy

    r = sc.render
    r.engine = "BLENDER_WORKBENCH"
    r.resolution_x, r.resolution_y, r.resolution_percentage = int(w), int(h), 100
    r.image_settings.file_format = "PNG"
    sc.view_settings.view_transform = "Standard"
    sh = sc.display.shading
    sh.light = "FLAT" if flat else "STUDIO"
    sh.color_type = "OBJECT"
    sh.show_cavity = not flat
    sc.display.render_aa = "16"
    sc.world = sc.world or bpy.data.worlds.new("bg")
    sc.world.color = _rgba(background)[:3]


def _render(sc, path: Path) -> None:
    import bpy

    sc.render.filepath = str(path)
    with bpy.context.temp_override(scene=sc):
        bpy.ops.render.render(write_still=True, scene=sc.name)


def blender_main(job: dict) -> None:
    """In the bpy process: the two renders."""
    import bpy
    from mathutils import Vector

    sys.path.insert(0, str(REPO))
    import wir3d_blender

    bpy.ops.wm.read_factory_settings(use_empty=True)
    wir3d_blender.register()
    sc = bpy.context.scene
    bpy.ops.wm.obj_import(filepath=job["mesh"])
    ob = bpy.context.selected_objects[0]
    bpy.context.view_layer.objects.active = ob
    ob.color = (0.78, 0.78, 0.78, 1.0)
    ob.data.shade_smooth()
    bpy.ops.wir3d.import_result(directory=job["result"])
    # the viewport: a perspective camera on the mesh's bounding box, from the front left, a little above
    corners = [ob.matrix_world @ Vector(c) for c in ob.bound_box]
    centre = sum(corners, Vector()) / 8
    radius = max((c - centre).length for c in corners)
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    cam.data.lens = 50
    eye = centre + Vector((1.5, 2.6, 0.9)).normalized() * radius * 2.7
    cam.location = eye
    cam.rotation_euler = (centre - eye).to_track_quat("-Z", "Y").to_euler()
    sc.collection.objects.link(cam)
    sc.camera = cam
    _workbench(sc, job["view"][0], job["view"][1], "#3a3a3a", flat=False)
    _render(sc, Path(job["out_view"]))
    # the panel, as WIR3D_PT_main.draw lays it out for this scene and object
    panel = bpy.types.WIR3D_PT_main
    rec = _Recorder()
    panel.draw(type("Panel", (), {"layout": rec})(), bpy.context)
    height, psc = _panel_scene(_rows(rec), job["panel_width"], panel.bl_label, panel.bl_category)
    _render(psc, Path(job["out_panel"]))
    print("WIR3D_PICTURE " + json.dumps({"rows": _rows(rec), "height": height}), flush=True)


def picture(result: Path, out: Path, mesh: Path | None = None) -> Path:
    from PIL import Image

    result = Path(result).resolve()
    if mesh is None:
        mesh = Path(json.loads((result / ".wir3d-run.json").read_text())["mesh"])
    with tempfile.TemporaryDirectory(prefix="wir3d_addon_picture_") as tmp:
        job = {"result": str(result), "mesh": str(mesh), "view": [600, 560], "panel_width": 380,
               "out_view": f"{tmp}/view.png", "out_panel": f"{tmp}/panel.png"}
        job_path = Path(tmp) / "job.json"
        job_path.write_text(json.dumps(job))
        r = subprocess.run([sys.executable, "-c", _BOOTSTRAP, __file__, "--blender", str(job_path)],
                           capture_output=True, text=True, timeout=600)
        if r.returncode != 0 or "WIR3D_PICTURE " not in r.stdout:
            raise RuntimeError((r.stdout + r.stderr)[-3000:])
        view, panel = Image.open(job["out_view"]).convert("RGB"), Image.open(job["out_panel"]).convert("RGB")
        sheet = Image.new("RGB", (view.width + panel.width, max(view.height, panel.height)),
                          tuple(int(THEME["region"][i:i + 2], 16) for i in (1, 3, 5)))
        sheet.paste(view, (0, 0))
        sheet.paste(panel, (view.width, 0))
        out.parent.mkdir(parents=True, exist_ok=True)
        sheet.save(out, optimize=True)
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--blender":
        blender_main(json.loads(Path(argv[1]).read_text()))
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("result", type=Path)
    ap.add_argument("--mesh", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "images" / "using" / "blender-addon.png")
    a = ap.parse_args(argv)
    print(picture(a.result, a.out, a.mesh))
    return 0


if __name__ == "__main__":
    sys.exit(main())
