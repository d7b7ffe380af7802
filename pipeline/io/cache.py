"""The cache layout: ``<cache root>/<mesh content hash>/<stage>-<key>/``.

The key of a stage hashes its own parameters and the keys of its inputs (``pipeline.stages``), so a
changed stage-II knob reruns only stage II and what follows. The root is ``cache/`` in the repository
unless ``WIR3D_CACHE`` names another folder.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

__all__ = ["REPO_ROOT", "cache_root", "stage_folder", "safe_name"]

REPO_ROOT = Path(__file__).resolve().parents[2]


def cache_root() -> Path:
    """``$WIR3D_CACHE`` if set, else ``<repo>/cache``."""
    env = os.environ.get("WIR3D_CACHE")
    return Path(env).expanduser().resolve() if env else REPO_ROOT / "cache"


def stage_folder(mesh_hash: str, stage: str, key: str) -> Path:
    """The cache folder of one stage of one mesh."""
    return cache_root() / mesh_hash / f"{stage}-{key}"


def safe_name(s: str) -> str:
    """``s`` with every run of characters other than letters, digits, ``_ . -`` replaced by ``_``."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s) or "mesh"
