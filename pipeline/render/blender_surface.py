"""The mesh object and its surface material in the Blender worker's scene (bpy 5.0.1; imported by
:mod:`pipeline.render.blender_worker` after ``bpy``, and by nothing else: bpy and numpy only).

The material's base colour is the texture (or the constant grey) times the per-corner Color Attribute
``COLOR_ATTRIBUTE`` (the mesh npz's ``colors``, sRGB-encoded); it feeds a Principled BSDF (the lit kinds)
and an Emission (the unlit ``albedo`` kind): :func:`surface_shader` links one of them to the output.
"""

import bpy  # noqa: I001  (already imported first by the worker)

import numpy as np

__all__ = ["COLOR_ATTRIBUTE", "weld", "build_mesh_object", "base_color", "surface_shader"]

COLOR_ATTRIBUTE = "Col"        # the per-corner colours of a mesh npz's ``colors``



def weld(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge vertices with identical positions (trimesh splits them at UV seams).

    Welded, smooth shading has continuous normals across the seams (split copies would each
    average only the faces on their side: a faint shading seam). Freestyle merges coincident vertices
    itself, so the line drawings are the same either way (checked on spot). Returns ``(unique_vertices, welded_faces, kept)`` where ``kept`` is a boolean mask of the
    input faces that are still triangles after welding (the UVs are read through it).
    """
    uniq, inverse = np.unique(vertices, axis=0, return_inverse=True)
    f = inverse.reshape(-1)[faces]
    kept = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    return uniq, f[kept], kept


def _mark_edges(me, vertices: np.ndarray, cut: np.ndarray | None) -> int:
    """Freestyle-mark the mesh's edges between the vertex pairs ``cut`` (M, 2) (indices into the npz's
    ``vertices``, welded here like the faces); returns how many edges were marked."""
    if cut is None or len(cut) == 0:
        return 0
    _, inverse = np.unique(vertices, axis=0, return_inverse=True)
    w = np.sort(inverse.reshape(-1)[cut], axis=1)
    want = set(map(tuple, w.tolist()))
    ev = np.empty(2 * len(me.edges), dtype=np.int64)
    me.edges.foreach_get("vertices", ev)
    ev = np.sort(ev.reshape(-1, 2), axis=1)
    hit = np.array([tuple(e) in want for e in ev.tolist()], dtype=bool)
    # bpy 5: Freestyle's edge marks are the generic boolean edge attribute "freestyle_edge"
    me.attributes.new("freestyle_edge", "BOOLEAN", "EDGE").data.foreach_set("value", hit)
    return int(hit.sum())


def build_mesh_object(mesh_npz: str, texture: str | None, grey: float):
    with np.load(mesh_npz) as data:
        vertices = np.asarray(data["vertices"], dtype=np.float64)
        faces = np.asarray(data["faces"], dtype=np.int64)
        uv = np.asarray(data["uv"], dtype=np.float64) if "uv" in data.files else None
        colors = np.asarray(data["colors"], dtype=np.float64) if "colors" in data.files else None
        cut = np.asarray(data["cut_edges"], dtype=np.int64) if "cut_edges" in data.files else None
    if uv is not None and uv.shape != (len(vertices), 2):
        raise ValueError(f"uv must be per-vertex (V, 2) = {(len(vertices), 2)}, got {uv.shape}")
    if colors is not None and colors.shape != (len(vertices), 3):
        raise ValueError(f"colors must be per-vertex (V, 3) = {(len(vertices), 3)}, got {colors.shape}")
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"bad mesh arrays: vertices {vertices.shape}, faces {faces.shape}")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError("face indices out of range")
    verts_w, faces_w, kept = weld(vertices, faces)

    me = bpy.data.meshes.new("Shape")
    # The mesh is given in the project's y-up world frame as is: the camera matrices come from
    # pipeline.cameras in the same frame, so no axis conversion is needed anywhere.
    me.from_pydata(verts_w.tolist(), [], faces_w.tolist())
    if uv is not None:
        # Blender loops of a from_pydata triangle mesh are in face order, three per face.
        layer = me.uv_layers.new(name="UVMap")
        layer.data.foreach_set("uv", uv[faces[kept]].astype(np.float32).ravel())
    if colors is not None:
        # per corner (the welded vertices may carry different colours on each side of a seam); the
        # colours are sRGB-encoded like texture pixels
        col = me.color_attributes.new(name=COLOR_ATTRIBUTE, type="FLOAT_COLOR", domain="CORNER")
        rgba = np.concatenate([np.clip(colors[faces[kept]], 0.0, 1.0),
                               np.ones((int(kept.sum()), 3, 1))], axis=-1)
        col.data.foreach_set("color_srgb", rgba.astype(np.float32).ravel())
    me.polygons.foreach_set("use_smooth", np.ones(len(me.polygons), dtype=bool))
    me.validate(clean_customdata=False)  # drops duplicate faces (with their UVs) if any
    me.update()
    marked = _mark_edges(me, vertices, cut)
    ob = bpy.data.objects.new("Shape", me)
    ob["wir3d_marked_edges"] = marked
    bpy.context.scene.collection.objects.link(ob)

    mat = bpy.data.materials.new("Surface")
    nt = mat.node_tree
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    bsdf.inputs["Roughness"].default_value = 0.7
    bsdf.inputs["Specular IOR Level"].default_value = 0.2
    if texture is not None and uv is None:
        raise ValueError("a texture was given but the mesh npz has no 'uv' array")
    base = base_color(nt, texture, colors is not None)
    # the unlit base colour for the "albedo" kind (configure_pass links it to the output for that pass)
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Strength"].default_value = 1.0
    if base is not None:
        nt.links.new(base, bsdf.inputs["Base Color"])
        nt.links.new(base, em.inputs["Color"])
    else:
        bsdf.inputs["Base Color"].default_value = (grey, grey, grey, 1.0)
        em.inputs["Color"].default_value = (grey, grey, grey, 1.0)
    me.materials.append(mat)
    return ob, len(me.vertices), len(me.polygons)


def base_color(nt, texture: str | None, colored: bool):
    """The output socket of the surface's base colour in node tree ``nt``: the texture (white without one)
    times the Color Attribute ``COLOR_ATTRIBUTE`` when ``colored``; None without either (a constant grey)."""
    out = None
    if texture is not None:
        tex = nt.nodes.new("ShaderNodeTexImage")
        tex.image = bpy.data.images.load(texture)
        tex.interpolation = "Linear"
        out = tex.outputs["Color"]
    if colored:
        attr = nt.nodes.new("ShaderNodeVertexColor")
        attr.layer_name = COLOR_ATTRIBUTE
        mix = nt.nodes.new("ShaderNodeMix")
        mix.data_type = "RGBA"
        mix.blend_type = "MULTIPLY"
        mix.clamp_result = True
        mix.inputs["Factor"].default_value = 1.0
        if out is not None:
            nt.links.new(out, mix.inputs[6])                                # A (colour)
        else:
            mix.inputs[6].default_value = (1.0, 1.0, 1.0, 1.0)
        nt.links.new(attr.outputs["Color"], mix.inputs[7])                  # B (colour)
        out = mix.outputs[2]                                                # Result (colour)
    return out


def surface_shader(ob, unlit: bool) -> None:
    """Link the material's Principled BSDF (lit) or its Emission of the base colour (unlit) to its output."""
    nt = ob.active_material.node_tree
    out = next(n for n in nt.nodes if n.type == "OUTPUT_MATERIAL")
    src = next(n for n in nt.nodes if n.type == ("EMISSION" if unlit else "BSDF_PRINCIPLED"))
    nt.links.new(src.outputs[0], out.inputs["Surface"])
