"""Headless Blender side of the add-on tests: runs after ``import bpy`` in its own process (bpy must come before
pymeshlab in a process, and the add-on runs in Blender's Python: nothing of the project is imported here).

Job (JSON file, argv[1])::

    {"zip": the built extension, "mesh": an OBJ to import with Blender's default axes (or null: a cube),
     "transform": {"location": [3], "rotation": [3] (radians), "scale": [3]} | null,
     "import": a result folder | null, "abstract": [{"executable": path, "out": dir}, ...]}

Installs the zip as Preferences > Get Extensions > Install from Disk does (``extensions.package_install_files``,
into ``$BLENDER_USER_RESOURCES``), then runs the add-on's operators and prints ``WIR3D_TEST {json}``: what was
registered, and every curve object made (spline, control points in the object's local coordinates,
parent, matrices, collection, distance of its ends to the mesh surface).
"""

import bpy  # noqa: I001  (first import of the process)

import json
import sys

from mathutils.bvhtree import BVHTree


def _matrix(m) -> list:
    return [list(row) for row in m]


def _registered() -> dict:
    pg = bpy.types.Scene.bl_rna.properties["wir3d"].fixed_type
    props = {p.identifier: p for p in pg.properties if p.identifier != "rna_type"}
    curves = props["curves"]
    return {
        "ops": sorted(o for o in dir(bpy.ops.wir3d) if not o.startswith("_")),
        "classes": sorted([n for n in ("WIR3D_PT_main", "WIR3D_OT_abstract", "WIR3D_OT_import_result")
                           if hasattr(bpy.types, n)] + [pg.identifier]),
        "panel": {k: getattr(bpy.types.WIR3D_PT_main, k) for k in ("bl_space_type", "bl_region_type", "bl_category")},
        "props": sorted(props),
        "curves": [curves.default, curves.hard_min, curves.hard_max],
        "preset": props["preset"].default, "up": [props["up"].default, [i.identifier for i in props["up"].enum_items]],
        "executable": props["executable"].default,
    }


def _curve_objects(target) -> list:
    out = []
    bvh = BVHTree.FromObject(target, bpy.context.evaluated_depsgraph_get()) if target is not None else None
    for ob in sorted((o for o in bpy.data.objects if o.type == "CURVE"), key=lambda o: o.name):
        sp = ob.data.splines
        pts = []
        if len(sp) and len(sp[0].bezier_points):
            a, b = sp[0].bezier_points[0], sp[0].bezier_points[-1]
            pts = [list(a.co), list(a.handle_right), list(b.handle_left), list(b.co)]
        ends = [bvh.find_nearest(sp[0].bezier_points[k].co)[3] for k in (0, -1)] if bvh is not None and pts else []
        out.append({"name": ob.name, "type": ob.type, "splines": len(sp), "spline_type": sp[0].type if len(sp) else None,
                    "n_points": len(sp[0].bezier_points) if len(sp) else 0, "points": pts,
                    "handle_types": [sp[0].bezier_points[0].handle_right_type, sp[0].bezier_points[-1].handle_left_type],
                    "parent": ob.parent.name if ob.parent else None,
                    "parent_inverse": _matrix(ob.matrix_parent_inverse), "basis": _matrix(ob.matrix_basis),
                    "world": _matrix(ob.matrix_world),
                    "collections": [c.name for c in ob.users_collection],
                    "collection_kind": [c.get("wir3d_kind") for c in ob.users_collection],
                    "curve": ob.get("wir3d_curve"), "stage": ob.get("wir3d_stage"), "kind": ob.get("wir3d_kind"),
                    "material": ob.data.materials[0].name if ob.data.materials else None,
                    "end_distance": ends})
    return out


def main(argv: list) -> int:
    job = json.loads(open(argv[1]).read())
    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = {"install": sorted(bpy.ops.extensions.package_install_files(
        filepath=job["zip"], repo="user_default", enable_on_install=True))}
    result["registered"] = _registered()
    sc = bpy.context.scene
    if job.get("mesh"):
        bpy.ops.wm.obj_import(filepath=job["mesh"])
        ob = bpy.context.selected_objects[0]
    else:
        bpy.ops.mesh.primitive_cube_add(size=1.0)
        ob = bpy.context.active_object
    bpy.context.view_layer.objects.active = ob
    t = job.get("transform")
    if t:
        ob.location, ob.scale = t["location"], t["scale"]
        ob.rotation_euler = t["rotation"]
    bpy.context.view_layer.update()
    result["object"] = {"name": ob.name, "world": _matrix(ob.matrix_world), "rotation": list(ob.rotation_euler),
                        "vertices": [list(v.co) for v in ob.data.vertices]}
    if job.get("import"):
        result["import_ret"] = sorted(bpy.ops.wir3d.import_result(directory=job["import"]))
        result["imported"] = _curve_objects(ob)
        result["collections"] = {c.name: {"kind": c.get("wir3d_kind"), "objects": len(c.objects),
                                          "children": [k.name for k in c.children]}
                                 for c in bpy.data.collections}
    result["abstract"] = []
    for spec in job.get("abstract", []):
        for o in [o for o in bpy.data.objects if o.type == "CURVE"]:
            bpy.data.objects.remove(o)
        sc.wir3d.executable, sc.wir3d.out_dir = spec["executable"], spec["out"]
        sc.wir3d.curves, sc.wir3d.preset = spec.get("curves", 40), spec.get("preset", "cpu")
        bpy.context.view_layer.objects.active = ob
        try:
            ret, error = sorted(bpy.ops.wir3d.abstract()), None
        except RuntimeError as e:  # an operator that reports an error raises it here
            ret, error = None, str(e)
        result["abstract"].append({"ret": ret, "error": error, "status": sc.wir3d.status,
                                   "running": sc.wir3d.running, "curves": _curve_objects(ob)})
    print("WIR3D_TEST " + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
