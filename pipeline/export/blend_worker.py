"""Blender (bpy 5) worker of the ``curves.blend`` export: writes, reads back and renders a curves scene.

Run by :mod:`pipeline.export.blend` as a script (``runpy.run_path``) after ``import bpy`` in a fresh
process, so it imports nothing from the project (no torch, no pymeshlab: see notes/environment.md §5);
everything comes in the job file::

    {"mode": "write", "out": path, "curves": [[[x, y, z] x 4], ...]  (original mesh coordinates),
     "stages": ["1", "2", "texture", ...] (display groups), "stage_names": {"1": "stage I", ...}, "colors": {"1": "#rrggbb", ...},
     "bevel": radius, "mesh": {"npz": path, "center": [3], "scale": s, "rotation": R?, "texture": path | null} | null,
     "camera": {"target": [3], "distance": d, "elev": deg, "fov_deg": deg, "frames": n, "res": px},
     "rotation": R (3 rows of 3; only when the file's up axis is not y),
     "render": {"png": path, "frame": k, "res": px, "samples": n} | null}
    {"mode": "read", "blend": path, "render": {...} | null}

Scene layout (``write``): an empty ``WIR3D`` turns the file's up axis into Blender's z-up (a +90 degree
rotation about x for a y-up file; times ``R`` when the job has a ``rotation``, the identity for a z-up file);
under it the mesh ``Shape`` (UVs, packed texture), one Bézier curve object
``curve_NNN`` per curve (one spline of two points: P0 with right handle P1, P3 with left handle P2, so
the object's local coordinates are exactly the control points in original mesh coordinates), bevelled
into a tube, with one material per stage; a pivot empty ``Turntable`` at the mesh centre carrying the
camera (under an empty ``Upright`` turned by ``R.T`` when rotated, so its y is the file's up axis),
rotated once around the up axis over ``frames`` frames (linear keys, azimuth as the pipeline's
turntable). Prints ``WIR3D_RESULT {json}`` at the end.
"""

import bpy  # noqa: I001  (first import of the process)

import json
import math
import sys

import numpy as np
from mathutils import Matrix, Vector

from pipeline.render.blender_worker import build_world  # bpy is imported: the worker module is safe here


def _linear(c: float) -> float:
    return c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4


def _rgba(hex_color: str) -> tuple[float, float, float, float]:
    h = hex_color.lstrip("#")
    return tuple(_linear(int(h[i:i + 2], 16) / 255.0) for i in (0, 2, 4)) + (1.0,)


def _material(name: str, color, roughness: float = 0.5, image=None, color_attribute: str | None = None):
    """A Principled material: ``image`` (or the plain ``color``; white under a colour attribute) times the
    per-corner colour attribute ``color_attribute`` when given."""
    mat = bpy.data.materials.new(name)
    nt = mat.node_tree
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Roughness"].default_value = roughness
    out = None
    if image is not None:
        tex = nt.nodes.new("ShaderNodeTexImage")
        tex.image = image
        out = tex.outputs["Color"]
    if color_attribute is not None:
        attr = nt.nodes.new("ShaderNodeVertexColor")
        attr.layer_name = color_attribute
        mix = nt.nodes.new("ShaderNodeMix")
        mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
        mix.inputs["Factor"].default_value = 1.0
        if out is not None:
            nt.links.new(out, mix.inputs[6])                      # A (colour)
        else:
            mix.inputs[6].default_value = (1.0, 1.0, 1.0, 1.0)
        nt.links.new(attr.outputs["Color"], mix.inputs[7])        # B (colour)
        out = mix.outputs[2]                                      # Result (colour)
    if out is not None:
        nt.links.new(out, bsdf.inputs["Base Color"])
    else:
        bsdf.inputs["Base Color"].default_value = color
    return mat


def _mesh_object(spec: dict, root):
    with np.load(spec["npz"]) as d:
        V = np.asarray(d["vertices"], np.float64) * float(spec["scale"]) + np.asarray(spec["center"], np.float64)
        if spec.get("rotation") is not None:  # original = R.T (normalised * scale + center)
            V = V @ np.asarray(spec["rotation"], np.float64)
        F = np.asarray(d["faces"], np.int64)
        uv = np.asarray(d["uv"], np.float64) if "uv" in d.files else None
        colors = np.asarray(d["colors"], np.float64) if "colors" in d.files else None
    # Weld the copies that UV seams split (smooth shading across seams); UVs stay per face corner.
    uniq, inv = np.unique(V, axis=0, return_inverse=True)
    Fw = inv.reshape(-1)[F]
    keep = (Fw[:, 0] != Fw[:, 1]) & (Fw[:, 1] != Fw[:, 2]) & (Fw[:, 0] != Fw[:, 2])
    me = bpy.data.meshes.new("Shape")
    me.from_pydata(uniq.tolist(), [], Fw[keep].tolist())
    image = None
    if uv is not None:
        layer = me.uv_layers.new(name="UVMap")
        layer.data.foreach_set("uv", uv[F[keep]].astype(np.float32).ravel())
        if spec.get("texture"):
            image = bpy.data.images.load(spec["texture"])
            image.pack()
    if colors is not None:  # per corner, sRGB-encoded (mesh.npz "colors")
        col = me.color_attributes.new(name="Col", type="FLOAT_COLOR", domain="CORNER")
        rgba = np.concatenate([np.clip(colors[F[keep]], 0, 1), np.ones((int(keep.sum()), 3, 1))], axis=-1)
        col.data.foreach_set("color_srgb", rgba.astype(np.float32).ravel())
    me.polygons.foreach_set("use_smooth", np.ones(len(me.polygons), dtype=bool))
    me.validate(clean_customdata=False)
    me.update()
    ob = bpy.data.objects.new("Shape", me)
    bpy.context.scene.collection.objects.link(ob)
    ob.parent = root
    me.materials.append(_material("Surface", (0.7, 0.7, 0.7, 1.0), 0.7, image,
                                  "Col" if colors is not None else None))
    return ob


def _curve_object(i: int, pts, mat, bevel: float, root):
    cu = bpy.data.curves.new(f"curve_{i:03d}", type="CURVE")
    cu.dimensions = "3D"
    cu.resolution_u = 24
    cu.bevel_depth = float(bevel)
    cu.bevel_resolution = 3
    cu.use_fill_caps = True
    sp = cu.splines.new("BEZIER")
    sp.bezier_points.add(1)
    a, b = sp.bezier_points
    for p in (a, b):
        p.handle_left_type = p.handle_right_type = "FREE"
    p0, p1, p2, p3 = (Vector(map(float, q)) for q in pts)
    a.co, a.handle_right, a.handle_left = p0, p1, p0 - (p1 - p0)
    b.co, b.handle_left, b.handle_right = p3, p2, p3 + (p3 - p2)
    ob = bpy.data.objects.new(f"curve_{i:03d}", cu)
    bpy.context.scene.collection.objects.link(ob)
    ob.parent = root
    cu.materials.append(mat)
    return ob


def _look_at(eye: Vector) -> Matrix:
    """Camera-to-parent matrix of a camera at ``eye`` looking at the origin, y up (OpenGL axes)."""
    fwd = (-eye).normalized()
    right = fwd.cross(Vector((0.0, 1.0, 0.0))).normalized()
    up = right.cross(fwd)
    m = Matrix.Identity(4)
    for r in range(3):
        m[r][0], m[r][1], m[r][2], m[r][3] = right[r], up[r], -fwd[r], eye[r]
    return m


def _fcurves(ob) -> list:
    """The F-curves of an object's action (Blender 4.4+ keeps them in the slot's channel bag)."""
    action = ob.animation_data.action
    from bpy_extras import anim_utils

    slot = getattr(ob.animation_data, "action_slot", None)
    if slot is not None and hasattr(anim_utils, "action_get_channelbag_for_slot"):
        bag = anim_utils.action_get_channelbag_for_slot(action, slot)
        if bag is not None:
            return list(bag.fcurves)
    return list(getattr(action, "fcurves", []))


def _camera(spec: dict, root, sc, rotation=None):
    pivot = bpy.data.objects.new("Turntable", None)
    sc.collection.objects.link(pivot)
    if rotation is None:
        pivot.parent = root
        pivot.location = Vector(map(float, spec["target"]))
    else:  # the pipeline's y-up axes inside the file's: the turntable orbits the file's up axis
        upright = bpy.data.objects.new("Upright", None)
        sc.collection.objects.link(upright)
        upright.parent = root
        upright.matrix_basis = Matrix.Translation(Vector(map(float, spec["target"]))) @ \
            Matrix([list(map(float, r)) for r in rotation]).transposed().to_4x4()
        pivot.parent = upright
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    sc.collection.objects.link(cam)
    cam.parent = pivot
    e = math.radians(float(spec["elev"]))
    d = float(spec["distance"])
    cam.matrix_basis = _look_at(Vector((d * math.cos(e), d * math.sin(e), 0.0)))
    cam.data.sensor_fit = "VERTICAL"
    cam.data.angle_y = math.radians(float(spec["fov_deg"]))
    cam.data.clip_start = 0.01 * d
    cam.data.clip_end = 100.0 * d
    sc.camera = cam
    n = int(spec["frames"])
    sc.frame_start, sc.frame_end = 1, n
    sc.render.fps = 12
    pivot.rotation_mode = "XYZ"
    # azimuth a at frame k: a = 360 (k - 1) / n; the eye (r cos e cos a, r sin e, r cos e sin a) is the
    # azimuth-0 eye turned by -a about y
    for frame, angle in ((1, 0.0), (n + 1, -2.0 * math.pi)):
        pivot.rotation_euler = (0.0, angle, 0.0)
        pivot.keyframe_insert("rotation_euler", index=1, frame=frame)
    for fc in _fcurves(pivot):
        for kp in fc.keyframe_points:
            kp.interpolation = "LINEAR"
    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = 3.0
    sc.collection.objects.link(sun)
    sun.parent = cam  # lit from the viewer's side in every frame
    sun.matrix_basis = Matrix.Rotation(math.radians(30), 4, "X") @ Matrix.Rotation(math.radians(-30), 4, "Y")
    return cam


def _render_settings(sc, res: int, samples: int) -> None:
    r = sc.render
    r.engine = "CYCLES"
    r.resolution_x = r.resolution_y = int(res)
    r.resolution_percentage = 100
    r.film_transparent = False
    sc.view_settings.view_transform = "Standard"
    sc.cycles.device = "CPU"
    sc.cycles.samples = int(samples)
    sc.cycles.use_denoising = False


def write(job: dict) -> dict:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    root = bpy.data.objects.new("WIR3D", None)
    sc.collection.objects.link(root)
    root.rotation_euler = (math.pi / 2.0, 0.0, 0.0)  # y-up (pipeline, OBJ) -> z-up (Blender)
    rotation = job.get("rotation")
    if rotation is not None:  # the file's axes -> y-up (R) -> z-up
        turn = Matrix.Rotation(math.pi / 2.0, 3, "X") @ Matrix([list(map(float, r)) for r in rotation])
        root.rotation_euler = turn.to_euler("XYZ")
    mats = {}
    for s in sorted(set(job["stages"])):
        name = job["stage_names"].get(str(s), f"stage {s}")
        mats[s] = _material(f"curves {name}", _rgba(job["colors"].get(str(s), "#000000")))
    for i, (pts, s) in enumerate(zip(job["curves"], job["stages"])):
        _curve_object(i, pts, mats[s], job["bevel"], root)
    if job.get("mesh"):
        _mesh_object(job["mesh"], root)
    _camera(job["camera"], root, sc, rotation)
    build_world(sc, ambient=0.35)  # camera rays see white paper, bounces a uniform ambient
    _render_settings(sc, job["camera"]["res"], 32)
    bpy.ops.wm.save_as_mainfile(filepath=job["out"], check_existing=False, compress=True)
    out = {"curves": len(job["curves"]), "blender": bpy.app.version_string}
    if job.get("render"):
        out["render"] = render(job["render"])
    return out


def read(job: dict) -> dict:
    bpy.ops.wm.open_mainfile(filepath=job["blend"])
    curves = []
    for ob in sorted((o for o in bpy.data.objects if o.type == "CURVE"), key=lambda o: o.name):
        sp = ob.data.splines[0]
        a, b = sp.bezier_points[0], sp.bezier_points[-1]
        curves.append({"name": ob.name, "points": [list(a.co), list(a.handle_right), list(b.handle_left), list(b.co)],
                       "material": ob.data.materials[0].name if ob.data.materials else None,
                       "bevel": ob.data.bevel_depth, "splines": len(ob.data.splines),
                       "bezier_points": len(sp.bezier_points)})
    sc = bpy.context.scene
    cams = []
    for k in (sc.frame_start, (sc.frame_start + sc.frame_end) // 2):
        sc.frame_set(k)
        cams.append({"frame": k, "location": list(sc.camera.matrix_world.translation)})
    meshes = [{"name": o.name, "vertices": len(o.data.vertices), "polygons": len(o.data.polygons),
               "uv_layers": len(o.data.uv_layers)} for o in bpy.data.objects if o.type == "MESH"]
    out = {"curves": curves, "meshes": meshes, "camera": cams, "frames": [sc.frame_start, sc.frame_end],
           "blender": bpy.app.version_string, "root_rotation": list(bpy.data.objects["WIR3D"].rotation_euler)}
    if job.get("render"):
        out["render"] = render(job["render"])
    return out


def render(spec: dict) -> dict:
    sc = bpy.context.scene
    sc.frame_set(int(spec.get("frame", 1)))
    _render_settings(sc, spec.get("res", 256), spec.get("samples", 16))
    sc.render.image_settings.file_format = "PNG"
    sc.render.filepath = spec["png"]
    bpy.ops.render.render(write_still=True)
    return {"png": spec["png"], "frame": sc.frame_current}


def main(argv: list[str]) -> int:
    job = json.loads(open(argv[1]).read())
    result = write(job) if job["mode"] == "write" else read(job)
    print("WIR3D_RESULT " + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
