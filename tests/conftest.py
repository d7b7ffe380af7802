"""Shared fixtures. Paths to the shared benchmark meshes are used in place (never copied).

A clone without ``../shared/meshes/`` (or with ``$WIR3D_SHARED_MESHES`` naming another folder, e.g.
``WIR3D_SHARED_MESHES=/nonexistent`` to simulate a bare clone) gets procedural stand-ins instead
(:mod:`pipeline.mesh.standins`), written on first use into a session temporary folder: each one has
the property of the shared mesh that the tests rely on, and the tests derive their expected numbers
from the file they are given, so the whole suite runs with no skip for missing meshes.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED_MESHES = Path(os.environ.get("WIR3D_SHARED_MESHES") or REPO / ".." / "shared" / "meshes").resolve()

#: shared mesh -> procedural stand-in (pipeline.mesh.standins.KINDS) with the property the tests use
STAND_INS = {
    "spot": "toy",                       # textured OBJ + MTL + PNG, UV seams, closed once welded
    "cow": "toy-untextured",             # closed, untextured, a few thousand faces
    "camel": "toy-uv-seams",             # UVs but no material: positions duplicated along the seams
    "vase": "missing-mtl",               # quads, open, mtllib naming a missing MTL
    "chair": "double-sided-parts",       # OBJ groups, every triangle with both windings, non-manifold
    "beetle": "messy-cad",               # holes, near-duplicate vertices, fins, missing MTL
    "bunny": "holes-unreferenced",       # a hole and unreferenced vertices
    "teapot": "patches",                 # unwelded patches: duplicated positions, boundaries
    "suzanne": "off-centre-quads",       # quads and triangles far from the origin, open pieces
    "armadillo": "dense",                # closed, more than 20k faces
}
#: the shared meshes that are textured (their stand-ins too)
TEXTURED = ("spot", "blub", "bob")  # the shared OBJs whose MTL names a texture image that loads

_procedural_root: Path | None = None


def _shared_file(name: str) -> Path:
    return SHARED_MESHES / name / f"{name}.obj"


def mesh_names() -> list[str]:
    """The meshes to parametrise over: the shared set when present, else the stand-ins' names."""
    names = sorted(p.parent.name for p in SHARED_MESHES.glob("*/*.obj") if p.stem == p.parent.name)
    return names or sorted(STAND_INS)


def shared_mesh(name: str) -> Path:
    """The shared mesh ``name`` if present, else its procedural stand-in (written on first use)."""
    p = _shared_file(name)
    if p.is_file():
        return p
    if name not in STAND_INS:
        raise LookupError(f"shared mesh {p} not available and '{name}' has no procedural stand-in "
                          f"(tests/conftest.py STAND_INS)")
    if _procedural_root is None:
        raise RuntimeError("shared_mesh() is for tests (the session fixture procedural_meshes sets it up)")
    from pipeline.mesh.standins import write_kind

    folder = _procedural_root / name
    done = next(folder.glob("*.obj"), None) if folder.is_dir() else None
    return done if done is not None else write_kind(STAND_INS[name], folder)


@pytest.fixture(scope="session", autouse=True)
def procedural_meshes(tmp_path_factory) -> Path:
    """Session folder holding the procedural stand-ins (filled lazily by :func:`shared_mesh`)."""
    global _procedural_root
    _procedural_root = tmp_path_factory.mktemp("procedural-meshes")
    yield _procedural_root
    _procedural_root = None


@pytest.fixture
def spot_path() -> Path:
    return shared_mesh("spot")


@pytest.fixture(autouse=True)
def _one_thread():
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def up_pair(folder: Path, up: str = "z", detail: float = 0.3) -> tuple[Path, Path]:
    """The untextured procedural toy (y-up) and the same mesh stored with ``up`` as its up axis (every vertex
    turned by ``R.T``, exactly: a signed permutation of the coordinates): ``(folder/y/toy.obj, folder/<up>/toy.obj)``."""
    import numpy as np

    from pipeline.geometry.frame import up_rotation
    from pipeline.mesh.procedural import toy_parts, write_obj

    vs, fs, n = [], [], 0
    for part in toy_parts(detail):
        V, F, _ = part.mesh()
        vs.append(V)
        fs.append(F + n)
        n += len(V)
    V, F = np.concatenate(vs), np.concatenate(fs)
    y = write_obj(folder / "y" / "toy.obj", V, [(None, F, None)])
    rotated = write_obj(folder / up.replace("-", "minus_") / "toy.obj", V @ up_rotation(up), [(None, F, None)])
    return y, rotated
