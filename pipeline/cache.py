"""Content hashes, cache folders and atomic writes.

Layout: ``<cache root>/<mesh content hash>/<stage>-<key>/`` where ``key`` hashes the stage's own
parameters *and the keys of its inputs*, so changing a stage-II knob reruns only stage II (and the
stages after it). The cache root is ``cache/`` in the repository unless ``WIR3D_CACHE`` names another
folder.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, Iterator

from .errors import UserError

REPO_ROOT = Path(__file__).resolve().parent.parent


def cache_root() -> Path:
    """``$WIR3D_CACHE`` if set, else ``<repo>/cache``."""
    env = os.environ.get("WIR3D_CACHE")
    return Path(env).expanduser().resolve() if env else REPO_ROOT / "cache"


def hash_json(obj: Any, n: int = 12) -> str:
    """Stable short hash of a JSON-serialisable object."""
    blob = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:n]


def _sha_file(h: "hashlib._Hash", path: Path) -> None:
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)


def mesh_content_hash(path: str | Path, n: int = 16) -> str:
    """Hash of the mesh file's bytes plus, for OBJ, the MTL and texture files it references.

    Raises:
        UserError: the path does not exist or is not a regular file.
    """
    p = Path(path)
    if not p.exists():
        raise UserError(f"mesh file not found: {p}")
    if not p.is_file():
        raise UserError(f"mesh path is not a file: {p}")
    h = hashlib.sha256()
    try:
        _sha_file(h, p)
        if p.suffix.lower() == ".obj":
            from .mesh import obj_side_files  # lazy: mesh imports trimesh

            for side in obj_side_files(p):
                h.update(side.name.encode())
                _sha_file(h, side)
    except OSError as e:
        raise UserError(f"cannot read mesh file {p}: {e.strerror}") from None
    return h.hexdigest()[:n]


def safe_name(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s) or "mesh"


@contextmanager
def atomic_dir(final: str | Path) -> Iterator[Path]:
    """Yield a temporary folder beside ``final``; on success rename it to ``final``.

    A failure (or a kill) leaves ``final`` untouched, so a half-written output never looks complete.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.tmp-", dir=final.parent))
    try:
        yield tmp
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextmanager
def atomic_open(path: str | Path, mode: str = "wb") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path`` for writing; rename it to ``path`` when the block succeeds.

    A failure (or a kill) leaves ``path`` as it was, so a half-written file never looks complete.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_open(path, "wb") as f:
        f.write(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_json(path: str | Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")
