"""What the add-on does to Blender data: export the selected mesh object for wir3d, and build the result's
strokes as Bézier curve objects (main thread only).

**Coordinates.** "Abstract" writes the object's evaluated mesh (modifiers applied) in its *local*
coordinates (``apply_transform=False``: its location, rotation and scale are not applied) with the OBJ axes
``forward Y, up Z``, so the file's coordinates are exactly the object's local Blender coordinates. wir3d
exports its curves in the file's coordinates (``original = R.T (points * scale + center)`` of
``curves.json``), so each imported curve object is parented to the mesh object with an identity local and
parent-inverse matrix: its control points are in the object's local coordinates, and the strokes sit on the
object wherever it is moved, turned or scaled. The ``--up`` axis is the object's local axis that points
up in the scene ("Auto"), or the one chosen. An object imported from a y-up OBJ with Blender's default axes
keeps its vertices in the file's coordinates (the importer turns the object, not the vertices), so
"Import result" of a result made from that file outside Blender lands on it too.
"""

from __future__ import annotations

from pathlib import Path

import bpy
from mathutils import Matrix, Vector

from .result import KINDS, read_result

__all__ = ["auto_up", "export_object", "import_result", "BEVEL"]

#: tube radius of the imported strokes, as a fraction of the mesh's normalisation scale (its radius)
BEVEL = 0.008
_AXES = {"x": Vector((1, 0, 0)), "y": Vector((0, 1, 0)), "z": Vector((0, 0, 1))}


def auto_up(ob) -> str:
    """The object's local axis (``x``, ``-y``, ...) that points most nearly up (+Z) in the scene."""
    m = ob.matrix_world.to_3x3()
    best = max(((sign * (m @ v).normalized().z, ("-" if sign < 0 else "") + name)
                for name, v in _AXES.items() for sign in (1, -1) if (m @ v).length > 0), key=lambda x: x[0])
    return best[1]


def export_object(context, ob, path: str | Path) -> Path:
    """Write ``ob``'s evaluated mesh to the OBJ ``path`` in its local coordinates (with its materials and
    textures beside it); the selection is restored afterwards."""
    path = Path(path)
    view_layer = context.view_layer
    selected = [o for o in view_layer.objects if o.select_get()]
    active = view_layer.objects.active
    try:
        for o in selected:
            o.select_set(False)
        ob.select_set(True)
        view_layer.objects.active = ob
        bpy.ops.wm.obj_export(filepath=str(path), export_selected_objects=True, apply_modifiers=True,
                              apply_transform=False, forward_axis="Y", up_axis="Z", export_uv=True,
                              export_normals=True, export_colors=True, export_materials=True,
                              path_mode="COPY", export_triangulated_mesh=True, export_animation=False)
    finally:
        ob.select_set(False)
        for o in selected:
            o.select_set(True)
        view_layer.objects.active = active
    if not path.is_file():
        raise RuntimeError(f"the OBJ export wrote nothing to {path}")
    return path


def _linear(c: float) -> float:
    return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4


def _rgba(hex_color: str) -> tuple[float, float, float, float]:
    h = hex_color.lstrip("#")
    return tuple(_linear(int(h[i:i + 2], 16) / 255.0) for i in (0, 2, 4)) + (1.0,)


def _material(kind: str):
    name, colour = KINDS[kind]
    mat = bpy.data.materials.get(f"WIR3D {name}")
    if mat is None:
        mat = bpy.data.materials.new(f"WIR3D {name}")
        rgba = _rgba(colour)
        mat.diffuse_color = rgba  # the viewport's solid mode
        bsdf = next((n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED"), None) if mat.node_tree else None
        if bsdf is not None:
            bsdf.inputs["Base Color"].default_value = rgba
            bsdf.inputs["Roughness"].default_value = 0.5
    return mat


def _curve_object(name: str, pts, bevel: float):
    cu = bpy.data.curves.new(name, type="CURVE")
    cu.dimensions = "3D"
    cu.resolution_u = 24
    cu.bevel_depth = bevel
    cu.bevel_resolution = 2
    cu.use_fill_caps = True
    sp = cu.splines.new("BEZIER")
    sp.bezier_points.add(1)
    a, b = sp.bezier_points
    for p in (a, b):
        p.handle_left_type = p.handle_right_type = "FREE"
    p0, p1, p2, p3 = (Vector(q) for q in pts)
    # one cubic: P0 with right handle P1, P3 with left handle P2 (the outer handles mirror them)
    a.co, a.handle_right, a.handle_left = p0, p1, p0 - (p1 - p0)
    b.co, b.handle_left, b.handle_right = p3, p2, p3 + (p3 - p2)
    return bpy.data.objects.new(name, cu)


def import_result(context, folder: str | Path, target=None) -> dict:
    """The strokes of the result ``folder`` as curve objects, one collection per stroke kind under a
    collection ``WIR3D <folder name>``; parented to ``target`` (in its local coordinates) when given, else in
    world coordinates. Returns ``{"collection": ..., "objects": [...], "kinds": {kind: collection}}``.

    Raises:
        ResultError: the folder has no readable ``curves.json``.
    """
    curves, doc = read_result(folder)
    label = Path(folder).resolve().name or "result"
    root = bpy.data.collections.new(f"WIR3D {label}")
    context.scene.collection.children.link(root)
    root["wir3d_result"] = str(Path(folder).resolve())
    bevel = BEVEL * float(doc["normalization"]["scale"])
    kinds: dict = {}
    objects = []
    for kind in KINDS:
        members = [c for c in curves if c.kind == kind]
        if not members:
            continue
        col = bpy.data.collections.new(f"{label}: {KINDS[kind][0]}")
        col["wir3d_kind"] = kind
        root.children.link(col)
        kinds[kind] = col
        mat = _material(kind)
        for c in members:
            ob = _curve_object(f"{label}_curve_{c.index:03d}", c.points, bevel)
            ob.data.materials.append(mat)
            ob.color = mat.diffuse_color
            ob["wir3d_curve"], ob["wir3d_stage"], ob["wir3d_kind"] = c.index, str(c.stage), kind
            col.objects.link(ob)
            if target is not None:
                ob.parent = target
                ob.matrix_parent_inverse = Matrix.Identity(4)
            ob.matrix_basis = Matrix.Identity(4)
            objects.append(ob)
    return {"collection": root, "objects": objects, "kinds": kinds}
