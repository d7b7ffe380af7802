"""The appearance of a loaded mesh in one representation: a texture image with per-vertex UVs, plus optional
per-vertex colours.

* ``uv`` (V, 2) + ``image`` (PIL, RGB or RGBA): the base colour. A file with one texture image covering every
  face keeps that image untouched (kind ``texture``). Anything more (several images, colour-only materials,
  faces without UVs beside textured ones) becomes an **atlas**: every distinct image a tile (times its glTF
  ``baseColorFactor``), every colour-only material (MTL ``Kd``, glTF ``baseColorFactor``) a small solid tile,
  faces of no known colour a grey tile (white when the file has vertex colours); UVs are remapped into their tile (vertices split where a corner's
  tile UV differs).
* ``colors`` (V, 3) float in [0, 1], sRGB-encoded like image pixels (PLY ``red green blue``, OBJ
  ``v x y z r g b``, glTF ``COLOR_0``, PLY face colours): multiplied with the image in the render (white
  where a part has none).

Colours of materials (``Kd``, ``baseColorFactor``) are linear, as Blender's Base Color; tiles store them
sRGB-encoded (Blender decodes the texture). An MTL image replaces its ``Kd`` (as Blender's OBJ importer);
a glTF texture is multiplied by its factor (the glTF rule). ``info`` is the record of ``mesh_meta.json``'s
``"appearance"`` block: kind (none | texture | atlas | material_colors | vertex_colors | mixed), the
materials, the images' sizes, the atlas size.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    import PIL.Image

__all__ = ["META_KEY", "Material", "Appearance", "GREY", "build_appearance", "none_info", "with_appearance",
           "srgb_encode", "srgb_decode", "image_key"]

#: key under ``Trimesh.metadata`` where the loaders leave what they found
META_KEY = "wir3d_load"

#: base colour of faces with no colour (linear; RenderSettings.grey renders untextured meshes the same)
GREY = 0.7
#: side of a solid colour tile (px); the UVs point at its centre, so no neighbour ever bleeds in
COLOR_TILE = 4
#: gap between atlas tiles (px) and the largest atlas side (images are scaled down to fit)
GAP = 2
MAX_ATLAS_SIDE = 8192


@dataclass
class Material:
    """One material as read from the file."""

    name: str
    image: "PIL.Image.Image | None" = None      # base-colour image (sRGB pixels)
    color: tuple[float, float, float] | None = None   # linear RGB: MTL Kd, glTF baseColorFactor
    image_file: str | None = None               # the file the image came from (None: embedded / none)
    multiply: bool = False                      # True: colour x image (glTF); False: image replaces it (MTL)


@dataclass
class Appearance:
    """What :func:`build_appearance` found; arrays index the (possibly re-split) vertices."""

    uv: np.ndarray | None                       # (V, 2) float64
    image: "PIL.Image.Image | None"
    colors: np.ndarray | None                   # (V, 3) float64 in [0, 1], sRGB-encoded
    info: dict[str, Any] = field(default_factory=dict)


def with_appearance(V: np.ndarray, F: np.ndarray, uv: np.ndarray | None, image, colors: np.ndarray | None,
                    meta: dict):
    """The loaders' result: a ``trimesh.Trimesh`` (``process=False``) with ``TextureVisuals`` when there are
    UVs (V, 2) and an image, ``metadata[META_KEY]`` = ``meta`` plus ``textured`` and ``colors`` ((V, 3) or
    None)."""
    import trimesh

    textured = uv is not None and image is not None
    if textured:
        if image.mode not in ("RGB", "RGBA"):
            image = image.convert("RGBA")
        mesh = trimesh.Trimesh(vertices=V, faces=F, process=False, validate=False,
                               visual=trimesh.visual.TextureVisuals(uv=uv, image=image))
    else:
        mesh = trimesh.Trimesh(vertices=V, faces=F, process=False, validate=False)
    mesh.metadata[META_KEY] = {**meta, "textured": textured, "colors": colors}
    return mesh


def srgb_encode(x: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> sRGB-encoded [0, 1] (the standard transfer curve)."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def srgb_decode(x: np.ndarray) -> np.ndarray:
    """sRGB-encoded [0, 1] -> linear [0, 1]."""
    x = np.clip(np.asarray(x, dtype=np.float64), 0.0, 1.0)
    return np.where(x <= 0.04045, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))


def image_key(img: "PIL.Image.Image") -> str:
    """Content key of an image (equal pixels, equal key)."""
    h = hashlib.sha1(f"{img.mode}{img.size}".encode())
    h.update(img.tobytes())
    return h.hexdigest()[:16]


def _image_from(px: np.ndarray) -> "PIL.Image.Image":
    from PIL import Image

    return Image.fromarray(np.ascontiguousarray(px, dtype=np.uint8), "RGB")


def _rgb(img: "PIL.Image.Image") -> np.ndarray:
    return np.asarray(img.convert("RGB"), dtype=np.uint8)


def _material_record(m: Material, faces: int, uses: str) -> dict:
    return {"name": m.name, "color": None if m.color is None else [round(float(c), 6) for c in m.color],
            "image": m.image_file if m.image_file else ("embedded" if m.image is not None else None),
            # (an image named but unusable: "image" holds its name, "image_size" is None)
            "image_size": list(m.image.size) if m.image is not None else None, "faces": int(faces),
            "uses": uses}


def none_info() -> dict:
    """The record of a mesh without any appearance."""
    return {"kind": "none", "materials": [], "atlas_size": None, "texture_size": None, "vertex_colors": False}


def _tile_of(m: Material | None, textured: bool, blank: float) -> tuple[str, Any]:
    if m is not None and textured:
        factor = m.color if (m.multiply and m.color is not None) else (1.0, 1.0, 1.0)
        return "image", (image_key(m.image), tuple(round(float(c), 6) for c in factor))
    color = m.color if (m is not None and m.color is not None) else (blank,) * 3
    return "color", tuple(round(float(c), 6) for c in color)


def _pack(sizes: list[tuple[int, int]]) -> tuple[list[tuple[int, int]], int, int]:
    """Shelf packing of (w, h) tiles: their (x, y) top-left corners and the atlas (W, H)."""
    order = sorted(range(len(sizes)), key=lambda i: (-sizes[i][1], -sizes[i][0]))
    area = sum((w + GAP) * (h + GAP) for w, h in sizes)
    W = max(max(w for w, _ in sizes), int(np.ceil(np.sqrt(area))))
    pos: list[tuple[int, int]] = [(0, 0)] * len(sizes)
    x = y = shelf = 0
    for i in order:
        w, h = sizes[i]
        if x > 0 and x + w > W:
            x, y, shelf = 0, y + shelf + GAP, 0
        pos[i] = (x, y)
        x += w + GAP
        shelf = max(shelf, h)
    return pos, W, y + shelf


def _tile_pixels(kind: str, key: Any, images: dict[str, "PIL.Image.Image"], scale: float) -> np.ndarray:
    if kind == "color":
        px = np.round(srgb_encode(np.asarray(key)) * 255).astype(np.uint8)
        return np.broadcast_to(px, (COLOR_TILE, COLOR_TILE, 3)).copy()
    img_key, factor = key
    img = images[img_key]
    if scale < 1.0:
        from PIL import Image

        img = img.resize((max(1, int(img.size[0] * scale)), max(1, int(img.size[1] * scale))),
                         Image.Resampling.LANCZOS)
    px = _rgb(img)
    if factor != (1.0, 1.0, 1.0):
        lin = srgb_decode(px / 255.0) * np.asarray(factor)[None, None]
        px = np.round(srgb_encode(lin) * 255).astype(np.uint8)
    return px


def build_appearance(V: np.ndarray, F: np.ndarray, face_mat: np.ndarray, materials: list[Material],
                     corner_uv: np.ndarray | None = None, vertex_colors: np.ndarray | None = None,
                     corner_colors: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray, Appearance]:
    """One texture (atlas) and per-vertex UVs / colours from materials and per-corner data.

    Args:
        V: (N, 3) vertices; F: (M, 3) faces.
        face_mat: (M,) index into ``materials`` per face, -1 = no material.
        materials: the file's materials.
        corner_uv: (M, 3, 2) UVs per face corner, NaN where a face has none; None = no UVs.
        vertex_colors: (N, 3) colours in [0, 1] (sRGB-encoded) or None.
        corner_colors: (M, 3, 3) colours per face corner (face colours) or None; wins over ``vertex_colors``.

    Returns:
        (V2, F2, appearance): vertices split where a vertex's corners differ in tile UV or colour (the
        unreferenced ones kept at the end), the faces on them, and the appearance. Without any image or
        material colour, and with per-vertex colours only, ``V`` and ``F`` are returned as given.
    """
    M = len(F)
    face_mat = np.asarray(face_mat, dtype=np.int64).reshape(M)
    has_uv = (np.zeros(M, bool) if corner_uv is None
              else np.isfinite(np.asarray(corner_uv)).all(axis=(1, 2)))
    mat_of = [materials[i] if i >= 0 else None for i in range(-1, len(materials))]  # mat_of[i + 1]
    textured_face = np.zeros(M, bool)
    for i, m in enumerate(materials):
        if m.image is not None:
            textured_face |= (face_mat == i) & has_uv
    colored_mat = {i for i, m in enumerate(materials) if m.color is not None and (face_mat == i).any()}
    any_vc = vertex_colors is not None or corner_colors is not None
    records = []
    for i, m in enumerate(materials):
        sel = face_mat == i
        n_tex = int((sel & textured_face).sum())
        uses = "image" if n_tex == int(sel.sum()) and n_tex else ("image+color" if n_tex else
                                                                ("color" if m.color is not None else "grey"))
        records.append(_material_record(m, int(sel.sum()), uses))
    info: dict[str, Any] = {"kind": None, "materials": records, "atlas_size": None, "texture_size": None,
                            "vertex_colors": any_vc, "notes": []}
    if not textured_face.any() and not colored_mat:
        if not any_vc:
            return V, F, Appearance(None, None, None, {**none_info(), "materials": records})
        if corner_colors is None:
            info["kind"] = "vertex_colors"
            return V, F, Appearance(None, None, np.asarray(vertex_colors, np.float64)[:, :3], info)

    # tiles: one per distinct (image, factor) among textured faces, one per distinct colour elsewhere
    tile_keys: list[tuple[str, Any]] = []
    face_tile = np.zeros(M, np.int64)
    images: dict[str, Any] = {}
    atlas = textured_face.any() or bool(colored_mat)
    if atlas:
        index: dict[tuple[str, Any], int] = {}
        for mi in range(-1, len(materials)):
            m = mat_of[mi + 1]
            for tex in (True, False):
                sel = (face_mat == mi) & (textured_face == tex)
                if not sel.any():
                    continue
                key = _tile_of(m, tex, 1.0 if any_vc else GREY)  # no colour: white under vertex colours
                if key[0] == "image":
                    images.setdefault(key[1][0], m.image)
                face_tile[sel] = index.setdefault(key, len(index))
        tile_keys = list(index)
    corner_out_uv = None
    image = None
    single = len(tile_keys) == 1 and tile_keys[0][0] == "image" and bool(textured_face.all())
    if single:  # one image on every face: no atlas, the UVs as they are (the factor baked in)
        k, key = tile_keys[0]
        img = images[key[0]]
        image = img if key[1] == (1.0, 1.0, 1.0) else _image_from(_tile_pixels(k, key, images, 1.0))
        corner_out_uv = np.asarray(corner_uv, np.float64)
        info["texture_size"] = list(image.size)
    elif atlas:
        sizes = [(COLOR_TILE, COLOR_TILE) if k == "color" else images[key[0]].size for k, key in tile_keys]
        scale = 1.0
        pos, W, H = _pack(sizes)
        while max(W, H) > MAX_ATLAS_SIDE:
            scale *= 0.5
            sizes = [(COLOR_TILE, COLOR_TILE) if k == "color" else
                     (max(1, int(images[key[0]].size[0] * scale)), max(1, int(images[key[0]].size[1] * scale)))
                     for k, key in tile_keys]
            pos, W, H = _pack(sizes)
        if scale < 1.0:
            info["notes"].append(f"atlas images scaled by {scale:g} to fit {MAX_ATLAS_SIDE} px")
        canvas = np.full((H, W, 3), 255, np.uint8)
        for (k, key), (x, y), (w, h) in zip(tile_keys, pos, sizes):
            px = _tile_pixels(k, key, images, scale)
            canvas[y:y + h, x:x + w] = px[:h, :w]
        image = _image_from(canvas)
        # corner UVs in the atlas: image tiles map [0, 1]^2 (wrapped once per face) onto the tile's texel
        # centres; colour tiles at their centre
        cu = np.full((M, 3, 2), 0.5)
        if corner_uv is not None:
            cu[textured_face] = np.asarray(corner_uv, np.float64)[textured_face]
        shift = np.floor(cu.min(axis=1, keepdims=True) + 1e-9)
        wrapped = cu - shift
        n_clamped = int(((wrapped > 1 + 1e-6).any(axis=(1, 2)) & textured_face).sum())
        if n_clamped:
            info["notes"].append(f"{n_clamped} faces span more than one texture repeat: UVs clamped in the atlas")
        wrapped = np.clip(wrapped, 0.0, 1.0)
        wrapped[~textured_face] = 0.5
        tx = np.asarray([p[0] for p in pos], np.float64)[face_tile][:, None]
        ty = np.asarray([p[1] for p in pos], np.float64)[face_tile][:, None]
        tw = np.asarray([s[0] for s in sizes], np.float64)[face_tile][:, None]
        th = np.asarray([s[1] for s in sizes], np.float64)[face_tile][:, None]
        u = (tx + 0.5 + wrapped[..., 0] * (tw - 1)) / W
        v = 1.0 - (ty + 0.5 + (1.0 - wrapped[..., 1]) * (th - 1)) / H
        corner_out_uv = np.stack([u, v], axis=-1)
        info["atlas_size"] = [W, H]
        info["texture_size"] = [W, H]
        info["tiles"] = len(tile_keys)

    # per-corner rows -> vertices
    cols = []
    if corner_out_uv is not None:
        cols.append(corner_out_uv.reshape(-1, 2))
    col_c = None
    if any_vc:
        col_c = (np.asarray(corner_colors, np.float64)[..., :3] if corner_colors is not None
                 else np.asarray(vertex_colors, np.float64)[:, :3][F])
        cols.append(col_c.reshape(-1, 3))
    vid = F.reshape(-1)
    rows = np.concatenate([vid[:, None].astype(np.float64)] + cols, axis=1)
    urows, inv = np.unique(rows, axis=0, return_inverse=True)
    new_vid = urows[:, 0].astype(np.int64)
    unused = np.setdiff1d(np.arange(len(V)), new_vid)
    V2 = np.concatenate([V[new_vid], V[unused]])
    F2 = inv.reshape(-1).reshape(-1, 3).astype(np.int64)
    k = 1
    uv2 = colors2 = None
    if corner_out_uv is not None:
        uv2 = np.concatenate([urows[:, k:k + 2], np.full((len(unused), 2), 0.5)])
        k += 2
    if any_vc:
        colors2 = np.concatenate([urows[:, k:k + 3], np.ones((len(unused), 3))])
    n_img = sum(1 for t, _ in tile_keys if t == "image")
    if any_vc and (atlas or single):
        info["kind"] = "mixed"
    elif any_vc:
        info["kind"] = "vertex_colors"
    elif single:
        info["kind"] = "texture"
    elif n_img == 0:
        info["kind"] = "material_colors"
    else:
        info["kind"] = "atlas"
    return V2, F2, Appearance(uv2, image, colors2, info)
