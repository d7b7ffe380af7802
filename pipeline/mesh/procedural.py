"""The procedural demo mesh of ``make demo``: a first run needs no mesh of its own.

The demo toy is a little striped cat built from closed surfaces of revolution (ellipsoid body, head and
snout, rounded-cylinder legs and tail, cone ears), placed with ``trimesh.transformations``. Every part
has its own chart in a 4 x 4 texture atlas, painted from the 3D position of each texel: stripes on the
back, a cream belly, white socks, black eyes, a pink nose, dark ear tips and a ringed tail. Stage I gets
silhouettes and creases to draw, stage II the texture edges. It is written as OBJ + MTL + PNG (one
material, UVs on every face, vertices split at UV seams, closed once welded by position), which
:func:`pipeline.mesh.clean.clean_mesh` loads textured and without a warning. It is asymmetric (head and
tail to one side, one ear tilted), so a mirrored render does not match.

The parts and the OBJ writer are also the building blocks of :mod:`pipeline.mesh.standins` (meshes with
the properties of the shared benchmark meshes, for the tests of a clone without them).

Command line::

    python -m pipeline.mesh.procedural demo OUT_DIR     # OUT_DIR/demo.obj + demo.mtl + demo.png
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import trimesh

from ..errors import OutputError, UserError
from ..io.atomic import atomic_open, atomic_write_text

__all__ = ["Part", "Toy", "toy", "toy_parts", "ellipse", "rounded_cylinder", "cone", "place", "write_obj",
           "write_textured_obj", "write_demo", "main"]

ORANGE, BROWN, CREAM = (232, 140, 38), (55, 30, 18), (246, 232, 204)
WHITE, BLACK, PINK = (250, 250, 250), (18, 18, 18), (236, 118, 140)
ATLAS = 4  # tiles per side


# ------------------------------------------------------------------------------------------------
# surfaces of revolution
# ------------------------------------------------------------------------------------------------
@dataclass
class Part:
    """A surface of revolution: ``profile`` (n, 2) of (radius, height) along the local z axis (an end with
    radius 0 is a pole, closed; any other an open rim), ``nu`` sectors, local -> world ``transform`` (4x4),
    and for textured parts a painter ``paint(points (..., 3) world, u, v) -> (..., 3) uint8`` evaluated on
    the texels of its chart."""

    name: str
    profile: np.ndarray
    nu: int
    transform: np.ndarray
    paint: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None = None

    def __post_init__(self) -> None:
        self.profile = np.array(self.profile, dtype=float)
        ends = self.profile[[0, -1], 0]
        self.profile[[0, -1], 0] = np.where(np.abs(ends) < 1e-9, 0.0, ends)   # exact poles: cos(pi/2) != 0

    def param(self) -> np.ndarray:
        """Arclength parameter in [0, 1] of the profile points."""
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(self.profile, axis=0), axis=1))]
        return s / s[-1]

    def points(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """World positions at parameters u (around, [0, 1]) and v (along the profile, [0, 1])."""
        s = self.param()
        r, z = np.interp(v, s, self.profile[:, 0]), np.interp(v, s, self.profile[:, 1])
        th = 2.0 * np.pi * u
        local = np.stack([r * np.cos(th), r * np.sin(th), z], axis=-1) + 0.0   # + 0.0: no -0.0
        return trimesh.transform_points(local.reshape(-1, 3), self.transform).reshape(local.shape)

    def polygons(self) -> tuple[np.ndarray, list[np.ndarray], np.ndarray]:
        """(V, 3) positions, [triangles at the start pole (nu, 3), quads (n, 4), triangles at the end pole],
        outward, and (V, 2) chart UVs in [0, 1]^2. An end of the profile with radius 0 is a pole (a fan),
        any other end an open rim. The seam column and the pole rows repeat positions exactly (split for
        the UVs, closed once welded by position)."""
        nu, s = self.nu, self.param()
        nv = len(s) - 1
        pole0, pole1 = self.profile[0, 0] == 0, self.profile[-1, 0] == 0
        U, S = np.meshgrid(np.linspace(0.0, 1.0, nu + 1), s)          # (nv + 1, nu + 1)
        P = self.points(U, S)
        P[:, -1] = P[:, 0]                                           # the seam: same positions
        if pole0:
            P[0, :], U[0] = P[0, 0], U[0] + 0.5 / nu                 # one position; mid-sector UVs
        if pole1:
            P[-1, :], U[-1] = P[-1, 0], U[-1] + 0.5 / nu
        idx = np.arange((nv + 1) * (nu + 1)).reshape(nv + 1, nu + 1)
        a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
        quads = np.stack([a, b, c, d], -1)                           # (nv, nu, 4)
        t0 = quads[0][:, [0, 2, 3]] if pole0 else np.zeros((0, 3), int)
        t1 = quads[-1][:, [0, 1, 2]] if pole1 else np.zeros((0, 3), int)
        q = quads[int(pole0): nv - int(pole1)].reshape(-1, 4)
        polys = [t0, q, t1]
        used, inv = np.unique(np.concatenate([p.ravel() for p in polys]), return_inverse=True)
        flat = np.split(inv, np.cumsum([p.size for p in polys])[:-1])       # re-indexed onto the used ones
        polys = [f.reshape(p.shape) for p, f in zip(polys, flat)]
        V, UV = P.reshape(-1, 3)[used], np.stack([U.ravel(), S.ravel()], axis=1)[used]
        if _signed_volume(V, _triangulate(polys)) < 0:
            polys = [p[:, ::-1] for p in polys]
        return V, polys, UV

    def mesh(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(V, 3) positions, (F, 3) outward triangles, (V, 2) chart UVs (see :meth:`polygons`)."""
        V, polys, UV = self.polygons()
        return V, _triangulate(polys), UV


def _triangulate(polys: list[np.ndarray]) -> np.ndarray:
    """Fan-triangulate blocks of polygons (n, k) into (F, 3), in order."""
    out = [p[:, [0, k, k + 1]] for p in polys for k in range(1, p.shape[1] - 1)] if polys else []
    return np.concatenate([o.reshape(-1, 3) for o in out]) if out else np.zeros((0, 3), int)


def _signed_volume(V: np.ndarray, F: np.ndarray) -> float:
    return float(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6.0)


def ellipse(n: int) -> np.ndarray:
    t = np.linspace(0.0, np.pi, n + 1)
    return np.stack([np.sin(t), -np.cos(t)], 1)


def rounded_cylinder(radius: float, length: float, n_cap: int = 4, n_side: int = 6) -> np.ndarray:
    t = np.linspace(0.0, np.pi / 2, n_cap + 1)
    cap0 = np.stack([radius * np.sin(t), radius * (1 - np.cos(t))], 1)
    side = np.stack([np.full(n_side - 1, radius), np.linspace(radius, length - radius, n_side + 1)[1:-1]], 1)
    cap1 = np.stack([radius * np.cos(t), length - radius + radius * np.sin(t)], 1)
    return np.concatenate([cap0, side, cap1])


def cone(radius: float, height: float, n: int = 6, tip: float = 0.2) -> np.ndarray:
    """A cone on a flat base with a rounded tip (``tip`` x radius): no needle point for the strokes."""
    base = np.stack([np.linspace(0, radius, 3), np.zeros(3)], 1)
    half = np.arctan2(radius, height)                      # half-angle at the apex
    rt = tip * radius
    zc = height - rt / np.sin(half)                        # centre of the tip sphere on the axis
    side = np.stack([np.linspace(radius, rt * np.cos(half), n + 1),
                     np.linspace(0, zc + rt * np.sin(half), n + 1)], 1)[1:]
    phi = np.linspace(half, np.pi / 2, 4)[1:]
    cap = np.stack([rt * np.cos(phi), zc + rt * np.sin(phi)], 1)
    return np.concatenate([base, side, cap])


def place(origin, axis, scale=(1.0, 1.0, 1.0), spin: float = 0.0) -> np.ndarray:
    """Local z -> ``axis`` at ``origin``, after scaling the local axes and spinning about local z."""
    m = trimesh.transformations.translation_matrix(origin)
    m = m @ trimesh.geometry.align_vectors([0.0, 0.0, 1.0], np.asarray(axis, float) / np.linalg.norm(axis))
    m = m @ trimesh.transformations.rotation_matrix(spin, [0, 0, 1])
    return m @ np.diag([*scale, 1.0])


def _near(P: np.ndarray, c, r: float) -> np.ndarray:
    return np.linalg.norm(P - np.asarray(c, float), axis=-1) < r


def _fill(P: np.ndarray, rgb) -> np.ndarray:
    return np.broadcast_to(np.asarray(rgb, np.uint8), P.shape).copy()


# ------------------------------------------------------------------------------------------------
# the toy
# ------------------------------------------------------------------------------------------------
HEAD_C, HEAD_R = np.array([0.64, 0.80, 0.07]), 0.23
EYES = [HEAD_C + HEAD_R * np.array(d) / np.linalg.norm(d) for d in ([1.0, 0.42, 0.45], [1.0, 0.42, -0.40])]


def _paint_body(P, u, v):
    img = _fill(P, ORANGE)
    stripe = np.sin(2 * np.pi * P[..., 0] / 0.15 + 1.2 * np.sin(2 * np.pi * u)) > 0.35
    img[stripe & (P[..., 1] > 0.42)] = BROWN
    img[P[..., 1] < 0.36] = CREAM
    return img


def _paint_head(P, u, v):
    img = _fill(P, ORANGE)
    img[(P[..., 1] > 0.9) & (np.sin(2 * np.pi * P[..., 2] / 0.07) > 0.3) & (P[..., 0] < 0.7)] = BROWN
    img[(P[..., 0] > 0.74) & (P[..., 1] < 0.79)] = CREAM
    for e in EYES:
        img[_near(P, e, 0.055)] = BLACK
        img[_near(P, e + [0.0, 0.02, 0.0], 0.015)] = WHITE
    return img


def _paint_snout(P, u, v):
    img = _fill(P, CREAM)
    img[(P[..., 0] > 0.93) & (P[..., 1] > 0.74)] = PINK
    return img


def _paint_leg(P, u, v):
    img = _fill(P, ORANGE)
    img[(P[..., 1] > 0.22) & (P[..., 1] < 0.28)] = BROWN
    img[P[..., 1] < 0.15] = WHITE
    return img


def _paint_ear(P, u, v):
    img = _fill(P, ORANGE)
    img[v > 0.78] = BROWN
    img[v < 0.3] = PINK
    return img


def _paint_tail(P, u, v):
    img = _fill(P, ORANGE)
    img[np.sin(2 * np.pi * v * 5) > 0.2] = BROWN
    img[v > 0.9] = WHITE
    return img


def toy_parts(detail: float = 1.0) -> list[Part]:
    """The parts of the toy (y up, about 1.9 long, standing on y = 0). ``detail`` scales the face count
    (1: about 6.5k triangles)."""
    n = lambda k: max(4, int(round(k * detail)))  # noqa: E731
    legs = [Part(f"leg{i}", rounded_cylinder(0.075, 0.50, n(4), n(6)), n(24),
                 place([x, 0.0, z], [0.03 * np.sign(x), 1.0, 0.05 * np.sign(z)]), _paint_leg)
            for i, (x, z) in enumerate([(0.33, 0.16), (0.33, -0.16), (-0.33, 0.16), (-0.33, -0.16)])]
    ears = [Part(f"ear{i}", cone(0.075, 0.16, n(6)), n(20), place(o, a), _paint_ear)
            for i, (o, a) in enumerate([([0.58, 0.99, 0.17], [0.0, 1.0, 0.45]),
                                        ([0.60, 1.00, -0.08], [0.25, 1.0, -0.2])])]
    return [
        Part("body", ellipse(n(26)), n(48), place([0.0, 0.52, 0.0], [1, 0, 0], (0.30, 0.28, 0.58)), _paint_body),
        Part("head", ellipse(n(20)), n(40), place(HEAD_C, [1, 0, 0.25], (HEAD_R,) * 3), _paint_head),
        Part("snout", ellipse(n(10)), n(24), place([0.84, 0.74, 0.10], [1, -0.2, 0.25], (0.09, 0.08, 0.11)),
             _paint_snout),
        *legs, *ears,
        Part("tail", rounded_cylinder(0.04, 0.55, n(4), n(12)), n(20),
             place([-0.48, 0.62, 0.0], [-0.8, 0.9, 0.55]), _paint_tail),
    ]


@dataclass
class Toy:
    vertices: np.ndarray       # (V, 3) split at UV seams
    faces: np.ndarray          # (F, 3)
    uv: np.ndarray             # (V, 2) atlas UVs (OBJ convention: v = 0 at the bottom of the image)
    texture: "object"          # PIL.Image RGB
    part_faces: list[tuple[str, slice]]


def toy(detail: float = 1.0, texture_size: int = 1024) -> Toy:
    """The demo toy with its atlas texture (``texture_size`` px square)."""
    from PIL import Image

    parts = toy_parts(detail)
    tile = texture_size // ATLAS
    margin = 2.0 / texture_size
    img = np.full((texture_size, texture_size, 3), 255, np.uint8)
    vs, fs, uvs, spans = [], [], [], []
    nv = nf = 0
    for k, part in enumerate(parts):
        V, F, UV = part.mesh()
        x0, y0 = (k % ATLAS) / ATLAS, (k // ATLAS) / ATLAS
        w = 1.0 / ATLAS - 2 * margin
        uvs.append(np.c_[x0 + margin + UV[:, 0] * w, y0 + margin + UV[:, 1] * w])
        # paint the whole tile (margin included, parameters clamped) from the texel's 3D position
        cols, rows = np.arange(tile) + (k % ATLAS) * tile, np.arange(tile) + (ATLAS - 1 - k // ATLAS) * tile
        tu = np.clip(((cols + 0.5) / texture_size - x0 - margin) / w, 0, 1)
        tv = np.clip(((1.0 - (rows + 0.5) / texture_size) - y0 - margin) / w, 0, 1)
        TU, TV = np.meshgrid(tu, tv)
        img[rows[0]:rows[-1] + 1, cols[0]:cols[-1] + 1] = part.paint(part.points(TU, TV), TU, TV)
        vs.append(V)
        fs.append(F + nv)
        spans.append((part.name, slice(nf, nf + len(F))))
        nv, nf = nv + len(V), nf + len(F)
    return Toy(np.concatenate(vs), np.concatenate(fs), np.concatenate(uvs), Image.fromarray(img), spans)


# ------------------------------------------------------------------------------------------------
# writing
# ------------------------------------------------------------------------------------------------
def write_obj(path: str | Path, vertices, blocks, *, vt=None, mtllib: str | None = None,
              usemtl: str | None = None, extra_vertices=None) -> Path:
    """Write an OBJ. ``blocks``: list of ``(group name or None, faces (n, k) 0-based, vt faces or None)``;
    polygons of any size k. ``extra_vertices`` are appended after the used ones (unreferenced)."""
    lines = ["# WIR3D procedural mesh (pipeline/mesh/procedural.py)"]
    if mtllib:
        lines.append(f"mtllib {mtllib}")
    V = np.asarray(vertices, float)
    if extra_vertices is not None:
        V = np.concatenate([V, np.asarray(extra_vertices, float)])
    lines += [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in V]
    if vt is not None:
        lines += [f"vt {a:.9g} {b:.9g}" for a, b in np.asarray(vt, float)]
    if usemtl:
        lines.append(f"usemtl {usemtl}")
    for name, faces, tfaces in blocks:
        if name:
            lines.append(f"g {name}")
        for k, f in enumerate(np.asarray(faces)):
            if tfaces is None:
                lines.append("f " + " ".join(str(i + 1) for i in f))
            else:
                lines.append("f " + " ".join(f"{i + 1}/{t + 1}" for i, t in zip(f, np.asarray(tfaces)[k])))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def write_textured_obj(out_dir: str | Path, name: str, vertices, faces, uv, image) -> Path:
    """``name``.obj + ``name``.mtl + ``name``.png in ``out_dir`` (one material, per-vertex UVs)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_open(out / f"{name}.png", "wb") as fh:
        image.save(fh, format="PNG")
    atomic_write_text(out / f"{name}.mtl", f"newmtl {name}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\n"
                                           f"map_Kd {name}.png\n")
    return write_obj(out / f"{name}.obj", vertices, [(None, faces, faces)], vt=uv, mtllib=f"{name}.mtl",
                     usemtl=name)


def write_demo(out_dir: str | Path, name: str = "demo") -> Path:
    """The demo toy as ``name``.obj / .mtl / .png in ``out_dir`` (checked: a folder, created); the OBJ path."""
    out = Path(out_dir).expanduser()
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out} names an existing file, not a folder; choose another output folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot create the output folder {out}: {e.strerror or e}") from None
    t = toy()
    return write_textured_obj(out, name, t.vertices, t.faces, t.uv, t.texture)


USAGE = "usage: python -m pipeline.mesh.procedural demo OUT_DIR"


def main(argv: list[str] | None = None) -> int:
    """``demo OUT_DIR``: write the demo toy; a bad call is one ``wir3d: error:`` line and exit status 2."""
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] in ("-h", "--help"):
        print(f"{USAGE}\n  writes OUT_DIR/demo.obj, demo.mtl and demo.png: a textured toy cat for a first run")
        return 0
    try:
        if len(args) != 2 or args[1].startswith("-"):
            raise UserError(f"expected 'demo OUT_DIR', got {' '.join(args) or 'nothing'} ({USAGE})")
        if args[0] != "demo":
            raise UserError(f"unknown procedural mesh '{args[0]}': the only one is 'demo' ({USAGE})")
        path = write_demo(args[1])
    except UserError as e:
        print(f"wir3d: error: {e}", file=sys.stderr)
        return 2
    print(f"wir3d: wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
