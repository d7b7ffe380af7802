"""Blender (bpy 5.0.1) worker: renders every view of one job in one process.

Run as ``python -m pipeline.render.blender_worker job.json`` (the parent,
:func:`pipeline.render.render_views`, starts it through a bootstrap that imports ``bpy`` before
anything else). It imports ``bpy`` first and never imports pymeshlab (their embree libraries clash,
see notes/environment.md section 5), torch or the rest of ``pipeline``: everything it needs comes in
the job file (it only reads the edge-type names from the import-light ``pipeline.render``, and builds the
mesh with :mod:`pipeline.render.blender_surface`, bpy and numpy only).

Job file (JSON)::

    {"mesh_npz": str, "texture": str | null, "out_dir": str,
     "cameras": [{"cam_to_world": 4x4, "fov_deg": float}, ...],
     "settings": {RenderSettings fields}, "kinds": ["freestyle", "surface", "depth"], "threads": int}

``kinds`` may also hold ``"freestyle_visible"``: the same Freestyle lines (same edge types, width and
samples) with hidden lines off whatever ``settings.hidden_lines`` says, so one job can write both the
hidden-line targets and the visible-only lines (3D line evidence, visible-line metrics); and ``"albedo"``:
the unlit base colour (texture x per-corner colours, or grey) on white, no shading.

The mesh npz may hold ``uv`` (V, 2) (with the job's ``texture``) and ``colors`` (V, 3) in [0, 1],
sRGB-encoded: a per-corner Color Attribute multiplied into the base colour.

One scene holds the mesh, a camera and a sun light parented to the camera; each pass only moves the
camera. The passes run kind-major (all Freestyle views, then all surface views, then all depth views)
so a pass's settings are set once and Cycles' persistent data can be reused between views.

Stdout protocol (everything else on stdout is Blender's own noise, which the parent logs):

* ``WIR3D_PROGRESS done total`` after every written image (``total`` = views x kinds);
* ``WIR3D_RESULT {json}`` once at the end: Blender version, per-kind wall and CPU seconds, counts.
"""

import bpy  # noqa: I001  (first import of the process, before numpy and anything that loads embree)

import json
import math
import os
import shutil
import sys
import time

import numpy as np
from mathutils import Matrix, Vector

from pipeline.render import EDGE_TYPES as _EDGE_TYPE_NAMES  # stdlib-only module, no torch / bpy
from pipeline.render.blender_surface import build_mesh_object, surface_shader  # bpy + numpy only

# Edge-type names accepted in RenderSettings.edge_types -> Freestyle lineset flag.
EDGE_TYPES = {name: f"select_{name}" for name in _EDGE_TYPE_NAMES}

# Surface lighting, in the camera frame (camera looks down -z, y up): a key sun from the upper left
# behind the viewer plus a dim uniform ambient, so every view is lit from the front and readable.
SUN_STRENGTH = 2.2
SUN_FROM_DEG = (45.0, 40.0)   # direction the light comes from: degrees above and to the left of the view axis
AMBIENT = 0.20                 # world radiance seen by shading rays (camera rays see pure white)


def log(msg: str) -> None:
    print(f"[wir3d-worker] {msg}", flush=True)


# ----------------------------------------------------------------------------------------------
# Scene construction (the mesh and its material: pipeline.render.blender_surface)
# ----------------------------------------------------------------------------------------------

def build_world(sc, ambient: float = AMBIENT):
    """Camera rays see pure white; every other ray sees a dim uniform ``ambient`` (also used by the .blend export)."""
    world = bpy.data.worlds.new("World")
    sc.world = world
    nt = world.node_tree
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    path = nt.nodes.new("ShaderNodeLightPath")
    white = nt.nodes.new("ShaderNodeBackground")
    white.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    white.inputs["Strength"].default_value = 1.0
    amb = nt.nodes.new("ShaderNodeBackground")
    amb.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    amb.inputs["Strength"].default_value = ambient
    mix = nt.nodes.new("ShaderNodeMixShader")
    out = nt.nodes.new("ShaderNodeOutputWorld")
    nt.links.new(path.outputs["Is Camera Ray"], mix.inputs["Fac"])
    nt.links.new(amb.outputs["Background"], mix.inputs[1])
    nt.links.new(white.outputs["Background"], mix.inputs[2])
    nt.links.new(mix.outputs["Shader"], out.inputs["Surface"])
    return world


def build_camera_and_light(sc):
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    sc.collection.objects.link(cam)
    sc.camera = cam
    cd = cam.data
    cd.type = "PERSP"
    cd.sensor_fit = "VERTICAL"
    cd.clip_start = 0.01
    cd.clip_end = 1000.0
    cd.shift_x = cd.shift_y = 0.0

    sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
    sun.data.energy = SUN_STRENGTH
    sun.data.angle = math.radians(10.0)  # slightly soft shadows
    sc.collection.objects.link(sun)
    sun.parent = cam  # the light moves with the camera: every view is lit from the viewer's side
    up, left = (math.radians(a) for a in SUN_FROM_DEG)
    to_light = Vector((-math.sin(left) * math.cos(up), math.sin(up), math.cos(left) * math.cos(up)))
    sun.matrix_parent_inverse = Matrix.Identity(4)
    # A sun shines along its local -z: point its +z at the light's side (camera frame).
    sun.matrix_basis = to_light.to_track_quat("Z", "Y").to_matrix().to_4x4()
    return cam, sun


def set_camera(cam, cam_to_world, fov_deg: float) -> None:
    # Blender cameras use OpenGL axes (look down local -z, y up), exactly like Camera.cam_to_world().
    cam.matrix_world = Matrix([list(map(float, row)) for row in cam_to_world])
    cam.data.angle_y = math.radians(fov_deg)


def setup_freestyle_lines(sc, s: dict):
    vl = sc.view_layers[0]
    vl.use_freestyle = True
    fs = vl.freestyle_settings
    fs.mode = "EDITOR"
    fs.use_culling = False
    fs.use_smoothness = False
    fs.as_render_pass = False
    fs.crease_angle = math.radians(float(s["crease_angle_deg"]))
    edge_types = set(s["edge_types"])
    unknown = edge_types - set(EDGE_TYPES)
    if unknown:
        raise ValueError(f"unknown Freestyle edge types {sorted(unknown)}; known: {sorted(EDGE_TYPES)}")
    fs.use_suggestive_contours = "suggestive_contour" in edge_types
    fs.use_ridges_and_valleys = "ridge_valley" in edge_types
    fs.use_material_boundaries = "material_boundary" in edge_types
    ls = fs.linesets[0] if len(fs.linesets) else fs.linesets.new("LineSet")
    ls.show_render = True
    # Paper: contours "without accounting for occlusions" -> no visibility selection at all.
    # (configure_pass sets it again per pass: "freestyle_visible" always selects by visibility.)
    ls.select_by_visibility = not bool(s["hidden_lines"])
    ls.visibility = "VISIBLE"
    ls.select_by_edge_types = True
    ls.select_by_face_marks = False
    ls.select_by_collection = False
    ls.select_by_image_border = False
    ls.edge_type_combination = "OR"
    ls.edge_type_negation = "INCLUSIVE"
    for name, attr in EDGE_TYPES.items():
        setattr(ls, attr, name in edge_types)
    if ls.linestyle is None:  # empty factory scene: the lineset has no linestyle
        ls.linestyle = bpy.data.linestyles.new("LineStyle")
    st = ls.linestyle
    st.color = (0.0, 0.0, 0.0)
    st.alpha = 1.0
    st.thickness = float(s["line_width_px"])
    st.thickness_position = "CENTER"
    st.use_chaining = True
    st.chaining = "PLAIN"
    st.caps = "ROUND"
    r = sc.render
    r.line_thickness_mode = "ABSOLUTE"  # thickness in pixels, independent of resolution
    r.line_thickness = 1.0


def setup_render(sc, res: int, threads: int) -> None:
    r = sc.render
    r.engine = "CYCLES"
    r.resolution_x = r.resolution_y = int(res)
    r.resolution_percentage = 100
    r.film_transparent = False
    r.dither_intensity = 0.0          # default 1.0 turns white into 254/255 noise
    r.use_persistent_data = True      # keep Cycles' scene between views that only move the camera
    if threads > 0:
        r.threads_mode = "FIXED"
        r.threads = int(threads)
    else:
        r.threads_mode = "AUTO"
    vs = sc.view_settings
    vs.view_transform = "Standard"    # AgX would map white 1.0 to 197
    vs.look = "None"
    vs.exposure = 0.0
    vs.gamma = 1.0
    sc.display_settings.display_device = "sRGB"
    c = sc.cycles
    c.device = "CPU"
    c.use_adaptive_sampling = False
    c.use_denoising = False
    c.pixel_filter_type = "BLACKMAN_HARRIS"
    c.use_light_tree = False          # one sun: the tree only costs time


def setup_device(sc, device: str) -> str:
    """Cycles on the GPU (OptiX, else CUDA) unless ``device`` is "cpu" or Blender finds no GPU; returns the
    compute backend used ("CPU", "OPTIX" or "CUDA")."""
    prefs = bpy.context.preferences.addons["cycles"].preferences if device != "cpu" else None
    for backend in ("OPTIX", "CUDA") if prefs is not None else ():
        try:
            prefs.compute_device_type = backend
            (getattr(prefs, "refresh_devices", None) or prefs.get_devices)()
        except (TypeError, AttributeError, RuntimeError):
            continue
        if any(d.type == backend for d in prefs.devices):
            for d in prefs.devices:
                d.use = d.type == backend
            sc.cycles.device = "GPU"
            return backend
    return "CPU"


def build_depth_compositor(sc, tmp_dir: str):
    sc.view_layers[0].use_pass_z = True
    ng = bpy.data.node_groups.new("Comp", "CompositorNodeTree")
    rl = ng.nodes.new("CompositorNodeRLayers")
    fo = ng.nodes.new("CompositorNodeOutputFile")
    fo.directory = tmp_dir
    fo.format.media_type = "IMAGE"
    fo.format.file_format = "OPEN_EXR"
    fo.format.color_depth = "32"
    fo.format.color_mode = "BW"
    fo.file_output_items.clear()
    fo.file_output_items.new("FLOAT", "Depth")
    ng.links.new(rl.outputs["Depth"], fo.inputs["Depth"])
    go = ng.nodes.new("NodeGroupOutput")
    ng.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
    ng.links.new(rl.outputs["Image"], go.inputs[0])
    return ng, fo


def read_exr_depth(path: str) -> np.ndarray:
    site = os.path.join(bpy.utils.resource_path("LOCAL"), "python", "lib",
                        f"python{sys.version_info.major}.{sys.version_info.minor}", "site-packages")
    if site not in sys.path:
        sys.path.append(site)
    import OpenImageIO as oiio  # ships inside the bpy wheel

    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise RuntimeError(f"cannot open depth EXR {path}: {oiio.geterror()}")
    try:
        z = np.asarray(inp.read_image(format="float"), dtype=np.float32)
    finally:
        inp.close()
    if z.ndim == 3:
        z = z[..., 0]
    z = z.copy()
    z[z >= 1e9] = np.inf  # Cycles writes 1e10 where no surface was hit
    return z


# ----------------------------------------------------------------------------------------------
# Passes
# ----------------------------------------------------------------------------------------------
def _png_output(sc, color_mode: str) -> None:
    """Plain 8-bit PNG output of the render result, compositor off."""
    r = sc.render
    r.use_compositing = False
    sc.compositing_node_group = None
    r.image_settings.file_format = "PNG"
    r.image_settings.color_mode = color_mode
    r.image_settings.color_depth = "8"


def _one_ray_per_pixel(sc, ob) -> None:
    """The surface seen by one camera ray through each pixel centre (no bounces, no Freestyle, no filter)."""
    r, c, vl = sc.render, sc.cycles, sc.view_layers[0]
    r.use_freestyle = False
    vl.use_freestyle = False
    ob.visible_camera = True
    vl.samples = 0
    c.samples = 1
    c.max_bounces = 0
    c.filter_width = 0.01


def configure_pass(sc, ob, kind: str, s: dict, comp) -> None:
    r, c = sc.render, sc.cycles
    vl = sc.view_layers[0]
    surface_shader(ob, unlit=kind == "albedo")
    r.film_transparent = kind == "albedo"   # the albedo's alpha is its surface mask
    if kind in ("freestyle", "freestyle_visible", "freestyle_cut"):
        # The line passes differ only in the lineset's selection: "freestyle" follows settings.hidden_lines,
        # "freestyle_visible" keeps only the lines Freestyle finds visible, "freestyle_cut" draws only the marked
        # edges (those CleanMesh's interior removal opened), hidden or not, to be erased from "freestyle".
        ls = vl.freestyle_settings.linesets[0]
        ls.select_by_visibility = True if kind == "freestyle_visible" else (
            False if kind == "freestyle_cut" else not bool(s["hidden_lines"]))
        ls.visibility = "VISIBLE"
        for name, attr in EDGE_TYPES.items():
            setattr(ls, attr, name == "edge_mark" if kind == "freestyle_cut" else name in set(s["edge_types"]))
        shortest = 0.0 if kind == "freestyle_cut" else float(s["min_line_px"])
        ls.linestyle.use_length_min = shortest > 0   # chains of fewer pixels are not drawn (the cut edges all are)
        ls.linestyle.length_min = shortest
        r.use_freestyle = True
        vl.use_freestyle = True
        ob.visible_camera = False           # surface invisible; Freestyle still draws its lines
        # The strokes are rendered in a separate scene that copies the scene's samples; the main
        # render only shows the white world (and tracing rays through an invisible mesh is not
        # free: 16 spp of it cost more than the strokes at 30k faces). So the view layer renders
        # 1 spp while the strokes keep freestyle_samples: identical images, ~40 % less CPU.
        c.samples = int(s["freestyle_samples"])
        c.use_layer_samples = "USE"
        vl.samples = 1
        c.max_bounces = 0
        c.filter_width = 1.5
        _png_output(sc, "BW")
    elif kind == "surface":
        r.use_freestyle = False
        vl.use_freestyle = False
        ob.visible_camera = True
        vl.samples = 0                      # 0 = the scene's samples
        c.samples = int(s["surface_samples"])
        c.max_bounces = 2
        c.diffuse_bounces = 1
        c.glossy_bounces = 1
        c.transparent_max_bounces = 0
        c.transmission_bounces = 0
        c.volume_bounces = 0
        c.filter_width = 1.5
        _png_output(sc, "RGB")
    elif kind == "albedo":
        # The unlit base colour: an emission of texture x colours, seen by camera rays only (no bounces),
        # one ray through each pixel centre (no anti-aliasing: every pixel is exactly one surface colour),
        # the Standard view transform (emission 1.0 -> 255): the texture's own pixel values. Saved as RGBA with
        # a transparent background: alpha 255 exactly where a camera ray hits the surface (the visible-surface mask
        # of the texture lines, so no depth pass is needed beside it); loaders composite it onto white.
        _one_ray_per_pixel(sc, ob)
        _png_output(sc, "RGBA")
    elif kind == "depth":
        # One sample through a (nearly) zero-width pixel filter: Cycles averages the Z pass over the
        # samples of a pixel (misses count as 0), so anti-aliasing would corrupt edge depths. One
        # ray through the pixel centre gives the exact depth there.
        _one_ray_per_pixel(sc, ob)
        r.use_compositing = True
        sc.compositing_node_group = comp
    else:
        raise ValueError(f"unknown render kind {kind!r}")


def render_job(job: dict) -> dict:
    t_start = time.time()
    out_dir = job["out_dir"]
    s = job["settings"]
    kinds = list(job["kinds"])
    cams = job["cameras"]
    res = int(s["res"])

    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    ob, nv, nf = build_mesh_object(job["mesh_npz"], job.get("texture"), float(s["grey"]))
    build_world(sc)
    cam, _sun = build_camera_and_light(sc)
    setup_render(sc, res, int(job.get("threads", 0)))
    cycles_device = setup_device(sc, str(s.get("device", "cpu")))
    if any(k.startswith("freestyle") for k in kinds):
        setup_freestyle_lines(sc, s)
    tmp_depth = os.path.join(out_dir, "_depth_exr")
    comp = None
    if "depth" in kinds:
        shutil.rmtree(tmp_depth, ignore_errors=True)
        os.makedirs(tmp_depth)
        comp, fo = build_depth_compositor(sc, tmp_depth)
    t_setup = time.time() - t_start
    log(f"scene ready: {nv} vertices, {nf} faces, {len(cams)} views, kinds {kinds}, {cycles_device}, setup {t_setup:.2f}s")

    total, done = len(cams) * len(kinds), 0
    seconds: dict[str, float] = {}
    cpu_seconds: dict[str, float] = {}
    per_view: dict[str, list[float]] = {}
    for kind in kinds:
        configure_pass(sc, ob, kind, s, comp)
        kdir = os.path.join(out_dir, kind)
        os.makedirs(kdir, exist_ok=True)
        t_kind, c_kind = time.time(), time.process_time()
        per_view[kind] = []
        for i, c in enumerate(cams):
            t0 = time.time()
            set_camera(cam, c["cam_to_world"], float(c["fov_deg"]))
            if kind == "depth":
                fo.file_name = f"{i:04d}_"
                bpy.ops.render.render(write_still=False)
                exr = [f for f in os.listdir(tmp_depth) if f.startswith(f"{i:04d}_") and f.endswith(".exr")]
                if len(exr) != 1:
                    raise RuntimeError(f"depth EXR for view {i} not found in {tmp_depth}: {exr}")
                z = read_exr_depth(os.path.join(tmp_depth, exr[0]))
                if z.shape != (res, res):
                    raise RuntimeError(f"depth map of view {i} has shape {z.shape}, expected {(res, res)}")
                np.save(os.path.join(kdir, f"{i:04d}.npy"), z)
            else:
                sc.render.filepath = os.path.join(kdir, f"{i:04d}.png")
                bpy.ops.render.render(write_still=True)
            per_view[kind].append(time.time() - t0)
            done += 1
            print(f"WIR3D_PROGRESS {done} {total}", flush=True)
        seconds[kind] = time.time() - t_kind
        cpu_seconds[kind] = time.process_time() - c_kind
    shutil.rmtree(tmp_depth, ignore_errors=True)
    return {"blender": bpy.app.version_string, "cycles_device": cycles_device, "vertices": nv, "faces": nf, "views": len(cams),
            "setup_s": t_setup, "seconds": seconds, "cpu_seconds": cpu_seconds, "per_view_s": per_view,
            "total_s": time.time() - t_start}


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: python -m pipeline.render.blender_worker job.json", file=sys.stderr)
        return 2
    with open(argv[1]) as f:
        job = json.load(f)
    result = render_job(job)
    print("WIR3D_RESULT " + json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
