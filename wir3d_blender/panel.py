"""The panel: 3D Viewport > Sidebar (N) > WIR3D, for the active mesh object."""

from __future__ import annotations

import bpy

__all__ = ["WIR3D_PT_main"]


class WIR3D_PT_main(bpy.types.Panel):
    """Abstract the active mesh object into 3D Bézier strokes, or import a result"""

    bl_idname = "WIR3D_PT_main"
    bl_label = "WIR3D curves"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "WIR3D"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        s = context.scene.wir3d
        ob = context.active_object
        if ob is not None and ob.type == "MESH":
            layout.label(text=ob.name, icon="MESH_DATA")
        else:
            layout.label(text="Select a mesh object", icon="INFO")
        col = layout.column()
        col.prop(s, "preset")
        col.prop(s, "curves")
        col.prop(s, "up")
        col = layout.column()
        col.prop(s, "executable")
        col.prop(s, "out_dir")
        row = layout.row()
        row.scale_y = 1.4
        row.enabled = not s.running
        row.operator("wir3d.abstract", icon="CURVE_BEZCURVE")
        layout.operator("wir3d.import_result", icon="IMPORT")
        if s.status:
            layout.box().label(text=s.status, icon="TIME" if s.running else "INFO")
