"""A real smoke result folder for the tests of what reads one (the SVG views, the Blender add-on)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from conftest import REPO, shared_mesh


def shared_cache(tmp_path_factory) -> Path:
    """A stage cache shared by the test processes of one pytest run (pytest-xdist gives each worker its own
    base temporary folder, under one parent): the smoke result's stages are computed once, the other
    process waits on the cache's locks and reuses them."""
    base = tmp_path_factory.getbasetemp()
    return (base.parent if base.name.startswith("popen-gw") else base) / "shared-smoke-cache"


def smoke_result(root: Path, mesh: str = "spot", timeout: float = 400, cache: Path | None = None) -> Path:
    """``Abstract`` of a shared mesh (its stand-in on a bare clone) with the ``smoke`` preset into
    ``root/<mesh>`` (cache ``cache``, default ``root/cache``); the 24 novel views are not rendered (the SVG
    views need only their cameras). Returns the result folder."""
    out, cache = root / mesh, cache or root / "cache"
    env = dict(os.environ, WIR3D_CACHE=str(cache))
    env.pop("WIR3D_VERBOSE", None)
    r = subprocess.run([sys.executable, "-m", "luigi", "--module", "tasks", "Abstract", "--mesh",
                        str(shared_mesh(mesh)), "--preset", "smoke", "--out", str(out),
                        "--set", "eval.novel_views=false"], cwd=REPO, env=env, capture_output=True, text=True,
                       timeout=timeout)
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads((out / "curves.json").read_text())["curves"]
    return out
