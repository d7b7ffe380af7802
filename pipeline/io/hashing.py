"""Stable content hashes of JSON values and of files."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Iterable

__all__ = ["hash_json", "files_hash"]


def hash_json(obj: Any, n: int = 12) -> str:
    """Stable short hash of a JSON-serialisable object (keys sorted)."""
    blob = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:n]


def files_hash(paths: Iterable[str | Path], n: int = 16) -> str:
    """Hash of the bytes of ``paths`` in order; every file after the first also contributes its name.

    Raises:
        OSError: a file cannot be read (callers turn this into a user error naming the file).
    """
    h = hashlib.sha256()
    for i, p in enumerate(Path(x) for x in paths):
        if i:
            h.update(p.name.encode())
        with open(p, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
    return h.hexdigest()[:n]
