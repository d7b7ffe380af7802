"""The cached stage folders behind a result folder.

``Abstract`` writes ``.wir3d-run.json`` (the final stage's key) into the result folder; every stage folder's
``stage_info.json`` names the keys of its inputs, so the whole chain is found from the cache without the
command line that made the result.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..io.cache import cache_root

__all__ = ["RUN_MARKER", "stage_folders"]

RUN_MARKER = ".wir3d-run.json"
_FINAL = "eval"


def _json(p: Path) -> dict:
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def stage_folders(result_dir: Path, cache: Path | None = None) -> dict[str, Path]:
    """Stage name -> cache folder for the result in ``result_dir`` (``{}`` when the marker or the cached
    folders are gone, e.g. after ``make clean-cache``)."""
    key = _json(Path(result_dir) / RUN_MARKER).get("key")
    root = Path(cache) if cache is not None else cache_root()
    if not key or not root.is_dir():
        return {}
    final = next(iter(sorted(root.glob(f"*/{_FINAL}-{key}"))), None)
    if final is None:
        return {}
    found: dict[str, Path] = {}
    todo = [(_FINAL, final)]
    while todo:
        name, folder = todo.pop()
        if name in found or not folder.is_dir():
            continue
        found[name] = folder
        for n, k in (_json(folder / "stage_info.json").get("inputs") or {}).items():
            todo.append((n, folder.parent / f"{n}-{k}"))
    return found
