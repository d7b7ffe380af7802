"""Atomic writes: a temporary path beside the target, renamed when complete.

A failure or a kill leaves the target as it was, so a half-written output never looks complete. The
temporary names carry the host and the process id (``.<name>.tmp-<host>-<pid>-<random>``) so that a later
run can remove what a killed run left behind without touching the work of a live process
(:func:`remove_stale_temporaries`). A leaf module: it imports nothing from the project.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, Iterator

__all__ = ["atomic_dir", "atomic_open", "atomic_write_bytes", "atomic_write_text", "atomic_write_json",
           "remove_stale_temporaries"]

_HOST = socket.gethostname().replace("-", "_") or "host"
_UMASK = os.umask(0)
os.umask(_UMASK)


def _tmp_prefix(name: str) -> str:
    return f".{name}.tmp-{_HOST}-{os.getpid()}-"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(folder: str | Path) -> list[Path]:
    """Remove temporary files and folders in ``folder`` left by dead processes of this host.

    Returns:
        the removed paths. Temporaries of live processes and of other hosts are kept.
    """
    folder = Path(folder)
    removed: list[Path] = []
    if not folder.is_dir():
        return removed
    for p in folder.iterdir():
        name = p.name
        if not name.startswith(".") or ".tmp-" not in name:
            continue
        parts = name.split(".tmp-", 1)[1].split("-")
        if len(parts) < 3 or parts[0] != _HOST or not parts[1].isdigit():
            continue
        pid = int(parts[1])
        if pid == os.getpid() or _pid_alive(pid):
            continue
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
        removed.append(p)
    return removed


@contextmanager
def atomic_dir(final: str | Path) -> Iterator[Path]:
    """Yield a temporary folder beside ``final``; on success rename it to ``final``.

    On failure the temporary folder is removed, and so is ``final``'s parent folder if this call
    created it and it is still empty (a rejected input leaves no empty folder in the cache).

    Several processes may build the same folder at once (two workers on one mesh, on one machine or on a
    shared file system): the first rename wins and the others discard their copy, so a finished folder
    is never deleted or replaced while another process reads it (a cached folder's content is fixed by
    its name, its cache key). An empty ``final`` (no file in it) is replaced.
    """
    final = Path(final)
    created_parent = not final.parent.exists()
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=_tmp_prefix(final.name), dir=final.parent))
    try:
        yield tmp
        try:
            os.rename(tmp, final)  # atomic; replaces an empty folder, fails on a non-empty one
        except OSError:
            if not (final.is_dir() and any(final.iterdir())):
                raise
            shutil.rmtree(tmp, ignore_errors=True)  # another process finished the same folder first
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if created_parent:
            try:
                final.parent.rmdir()
            except OSError:
                pass
        raise


@contextmanager
def atomic_open(path: str | Path, mode: str = "wb") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path`` for writing; rename it to ``path`` when the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=_tmp_prefix(path.name), dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_UMASK)  # mkstemp makes 0600; a result file gets the usual permissions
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
