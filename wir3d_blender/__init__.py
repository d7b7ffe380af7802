"""WIR3D curves for Blender: abstract the selected mesh object into a few 3D Bézier strokes with the ``wir3d``
command, or import a wir3d result folder, as Bézier curve objects parented to the object, one collection
per stroke kind (stage I, stage II, texture strokes, refine).

A Blender 4.2+ extension (``blender_manifest.toml``); build the zip with ``make blender-addon`` and install it
with Preferences > Get Extensions > Install from Disk. The panel is in the 3D Viewport's sidebar, tab WIR3D.
It needs the ``wir3d`` command (the project's console command) on PATH or named in the panel; it imports
nothing from the project itself.
"""

from __future__ import annotations

import bpy
from bpy.app.handlers import persistent
from bpy.props import PointerProperty

from .ops import WIR3D_OT_abstract, WIR3D_OT_import_result, WIR3D_PG_settings
from .panel import WIR3D_PT_main

CLASSES = (WIR3D_PG_settings, WIR3D_OT_import_result, WIR3D_OT_abstract, WIR3D_PT_main)


@persistent
def _not_running(*_args) -> None:
    """A file saved while a command ran opens with no command running."""
    for sc in bpy.data.scenes:
        sc.wir3d.running = False


def register() -> None:
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.wir3d = PointerProperty(type=WIR3D_PG_settings)
    bpy.app.handlers.load_post.append(_not_running)


def unregister() -> None:
    if _not_running in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_not_running)
    del bpy.types.Scene.wir3d
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
