"""Small procedural files with every kind of appearance (written into a test's folder), shared by the
appearance tests of tests/mesh and tests/render.

Each scene is a few flat quads in the z = 0 plane (facing +z, the camera of elevation 0 / azimuth 90) and
spheres; ``probes`` lists points (original frame) with the sRGB colour the albedo must show there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image

RED, GREEN, BLUE, YELLOW = (255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0)
MAGENTA, CYAN, ORANGE, GREY = (255, 0, 255), (0, 255, 255), (255, 128, 0), (218, 218, 218)


def halves(a, b, size=16, vertical=False) -> Image.Image:
    """A ``size`` square image: colour ``a`` on the left (top) half, ``b`` on the right (bottom)."""
    px = np.zeros((size, size, 3), np.uint8)
    if vertical:
        px[: size // 2], px[size // 2:] = a, b
    else:
        px[:, : size // 2], px[:, size // 2:] = a, b
    return Image.fromarray(px)


def quad(cx: float, cy: float, h: float = 0.4) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(4, 3) corners of a square centred at (cx, cy, 0), (4, 2) UVs (u right, v up), (2, 3) faces."""
    V = np.array([[cx - h, cy - h, 0], [cx + h, cy - h, 0], [cx + h, cy + h, 0], [cx - h, cy + h, 0]], float)
    return V, np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float), np.array([[0, 1, 2], [0, 2, 3]])


def sphere(cx: float, cy: float, r: float, sub: int = 3):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=sub, radius=r)
    return np.asarray(s.vertices) + [cx, cy, 0.0], np.asarray(s.faces)


def obj_scene(folder: Path) -> tuple[Path, list]:
    """One OBJ: textures per material (Windows paths), Kd only, a missing image (Kd fallback), ``v x y z r g
    b`` colours on faces without a material, and a two-colour sphere (two Kd materials)."""
    (folder / "textures").mkdir(parents=True, exist_ok=True)
    halves(RED, GREEN).save(folder / "textures" / "a.png")
    halves(BLUE, YELLOW, vertical=True).save(folder / "b.png")
    (folder / "scene.mtl").write_text(
        "newmtl texA\nKd 1 1 1\nmap_Kd textures\\\\a.png\n"
        "newmtl texB\nKd 0.5 0.5 0.5\nmap_Kd .\\b.png\n"
        "newmtl kdC\nKd 1 0 1\n"
        "newmtl lostD\nKd 0 1 1\nmap_Kd missing.png\n"
        "newmtl top\nKd 1 0 0\nnewmtl bottom\nKd 0 0 1\n")
    lines = ["mtllib scene.mtl"]
    count = {"v": 0, "vt": 0}

    def add(V, F, UV=None, color=None, mats=((None, None),)):
        v0, t0 = count["v"], count["vt"]
        for p in V:
            lines.append("v %g %g %g" % tuple(p) + (" %g %g %g" % tuple(color) if color is not None else ""))
        if UV is not None:
            lines.extend("vt %g %g" % tuple(t) for t in UV)
        for mat, sel in mats:
            if mat:
                lines.append(f"usemtl {mat}")
            for f in (F if sel is None else F[sel]):
                lines.append("f " + " ".join(f"{v0 + i + 1}/{t0 + i + 1}" if UV is not None else f"{v0 + i + 1}"
                                             for i in f))
        count["v"] += len(V)
        count["vt"] += 0 if UV is None else len(UV)

    probes = []
    V, UV, F = quad(0.0, -0.5)
    add(V, F, color=(1.0, 0.5, 0.0))                      # no material: its vertex colour (orange)
    probes.append(((0.0, -0.5), ORANGE))
    V, UV, F = quad(-1.0, 0.5)
    add(V, F, UV, mats=(("texA", None),))
    probes += [((-1.2, 0.5), RED), ((-0.8, 0.5), GREEN)]
    V, UV, F = quad(0.0, 0.5)
    add(V, F, UV, mats=(("texB", None),))
    probes += [((0.0, 0.7), BLUE), ((0.0, 0.3), YELLOW)]
    V, UV, F = quad(1.0, 0.5)
    add(V, F, mats=(("kdC", None),))                       # colour only, no UVs
    probes.append(((1.0, 0.5), MAGENTA))
    V, UV, F = quad(-1.0, -0.5)
    add(V, F, UV, mats=(("lostD", None),))                 # its image is missing: Kd
    probes.append(((-1.0, -0.5), CYAN))
    SV, SF = sphere(1.0, -0.5, 0.4)
    up = SV[SF].mean(axis=1)[:, 1] > -0.5
    add(SV, SF, mats=(("top", up), ("bottom", ~up)))
    probes += [((1.0, -0.3), RED), ((1.0, -0.7), BLUE)]
    (folder / "scene.obj").write_text("\n".join(lines) + "\n")
    return folder / "scene.obj", probes


def ply_scene(folder: Path) -> tuple[Path, list]:
    """An ASCII PLY with ``red green blue`` uchar vertex properties: a red quad and a blue one (a colour
    seam: the two share an edge's positions)."""
    folder.mkdir(parents=True, exist_ok=True)
    VA, _, FA = quad(-0.4, 0.0)
    VB, _, FB = quad(0.4, 0.0)
    V = np.r_[VA, VB]
    F = np.r_[FA, FB + 4]
    C = [RED] * 4 + [BLUE] * 4
    head = ["ply", "format ascii 1.0", f"element vertex {len(V)}", "property float x", "property float y",
            "property float z", "property uchar red", "property uchar green", "property uchar blue",
            f"element face {len(F)}", "property list uchar int vertex_indices", "end_header"]
    body = ["%g %g %g %d %d %d" % (*p, *c) for p, c in zip(V, C)] + ["3 %d %d %d" % tuple(f) for f in F]
    p = folder / "colors.ply"
    p.write_text("\n".join(head + body) + "\n")
    return p, [((-0.5, 0.0), RED), ((0.5, 0.0), BLUE)]


def glb_scene(folder: Path) -> tuple[Path, list]:
    """A GLB of four primitives and materials: a texture; a texture x baseColorFactor; a baseColorFactor
    without texture (no UVs); vertex colours (COLOR_0)."""
    import trimesh
    from trimesh.visual.material import PBRMaterial

    folder.mkdir(parents=True, exist_ok=True)
    scene = trimesh.Scene()

    def part(cx, cy, visual, name):
        V, UV, F = quad(cx, cy)
        m = trimesh.Trimesh(V, F, process=False)
        m.visual = visual(UV)
        scene.add_geometry(m, node_name=name, geom_name=name)

    part(-0.5, 0.5, lambda uv: trimesh.visual.TextureVisuals(
        uv=uv, material=PBRMaterial(name="tex", baseColorTexture=halves(RED, GREEN))), "tex")
    white_grey = halves((255, 255, 255), (128, 128, 128), vertical=True)
    part(0.5, 0.5, lambda uv: trimesh.visual.TextureVisuals(
        uv=uv, material=PBRMaterial(name="tinted", baseColorTexture=white_grey,
                                    baseColorFactor=[0, 255, 0, 255])), "tinted")
    part(-0.5, -0.5, lambda uv: trimesh.visual.TextureVisuals(
        material=PBRMaterial(name="plain", baseColorFactor=[255, 0, 255, 255])), "plain")
    part(0.5, -0.5, lambda uv: trimesh.visual.ColorVisuals(vertex_colors=np.tile([0, 255, 255, 255], (4, 1))),
         "painted")
    p = folder / "scene.glb"
    scene.export(p)
    return p, [((-0.7, 0.5), RED), ((-0.3, 0.5), GREEN), ((0.5, 0.7), GREEN), ((0.5, 0.3), (0, 128, 0)),
               ((-0.5, -0.5), MAGENTA), ((0.5, -0.5), CYAN)]


def grey_sphere(folder: Path) -> Path:
    """A sphere without any appearance (OBJ, positions and faces only)."""
    folder.mkdir(parents=True, exist_ok=True)
    V, F = sphere(0.0, 0.0, 1.0)
    p = folder / "grey.obj"
    p.write_text("".join("v %g %g %g\n" % tuple(v) for v in V) + "".join("f %d %d %d\n" % tuple(f + 1) for f in F))
    return p
