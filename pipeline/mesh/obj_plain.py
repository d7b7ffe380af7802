"""The OBJ reader's fast path for plain triangle files (scans, ``v x y z`` / ``f a b c`` lines only), vectorised over
the file's bytes with numpy, and a fast duplicate-row count; :mod:`pipeline.mesh.obj` falls back to its line-by-line
reader for anything else."""

from __future__ import annotations

import numpy as np

__all__ = ["read_plain_obj", "duplicate_rows"]

_FLOAT_CHARS = b"0123456789+-.eE \t\n"
_INT_CHARS = b"0123456789 \t\n"


def _byte_table(chars: bytes) -> np.ndarray:
    t = np.zeros(256, bool)
    t[np.frombuffer(chars, np.uint8)] = True
    return t


_FLOAT_OK, _INT_OK, _BLANK = _byte_table(_FLOAT_CHARS), _byte_table(_INT_CHARS), _byte_table(b" \t\n")


def _line_bytes(buf: np.ndarray, starts: np.ndarray, ends: np.ndarray, lines: np.ndarray) -> bytes:
    """The bytes of ``lines`` from their third character to their line end (inclusive), one after the other."""
    edge = np.zeros(len(buf) + 1, np.int8)
    edge[starts[lines] + 2] += 1
    edge[ends[lines] + 1] -= 1
    return buf[np.cumsum(edge[:-1], dtype=np.int8).view(bool)].tobytes()


def read_plain_obj(data: bytes) -> tuple[np.ndarray, np.ndarray, list[int]] | None:
    """The fast path of a plain triangle OBJ (scans): only ``v x y z`` / ``f a b c`` lines (positive indices, no
    slashes), comments and blank lines, ASCII. Returns (V (Nv, 3), faces (F, 3) 0-based, face line numbers), the
    same arrays the line-by-line reader makes, or None for anything else (that reader then handles the file).

    Vectorised over the bytes (no Python object per line: 1.9 M faces in about a second): line ends, the first two
    characters of each line, the lines' token counts and the characters of their numbers are checked with numpy."""
    if not data.isascii() or any(c in data for c in (b"\\", b"\x0b", b"\x0c", b"\x1c", b"\x1d", b"\x1e")):
        return None
    import warnings

    data = data.replace(b"\r\n", b"\n")
    if b"\r" in data:
        return None  # old Mac line ends
    if not data.endswith(b"\n"):
        data += b"\n"
    buf = np.frombuffer(data, np.uint8)
    ends = np.flatnonzero(buf == 10)  # one line per '\n' (= bytes.splitlines() here)
    starts = np.empty_like(ends)
    starts[0], starts[1:] = 0, ends[:-1] + 1
    b0 = buf[starts]                                   # '\n' for an empty line
    b1 = buf[np.minimum(starts + 1, len(buf) - 1)].copy()
    b1[ends - starts < 2] = 10
    is_v, is_f = (b0 == ord("v")) & (b1 == ord(" ")), (b0 == ord("f")) & (b1 == ord(" "))
    if not is_v.any() or not is_f.any():
        return None
    for i in np.flatnonzero(~(is_v | is_f)):  # comments and blank lines only (a handful in a scan)
        line = data[starts[i]:ends[i]]
        if line[:1] != b"#" and line.strip():
            return None
    # the characters after "v " / "f ": those of numbers (nan, inf, hex, '1_000', '-1', 'a/b': the general reader)
    for ok, kind in ((_FLOAT_OK, is_v), (_INT_OK, is_f)):
        bad = np.flatnonzero(~ok[buf])
        line = np.searchsorted(ends, bad)
        if (kind[line] & (bad - starts[line] >= 2)).any():
            return None
    # three numbers on every v / f line: four tokens with the "v" / "f"
    word = ~_BLANK[buf]
    first = np.flatnonzero(word[1:] & ~word[:-1]) + 1
    if word[0]:
        first = np.concatenate([[0], first])
    tokens = np.bincount(np.searchsorted(ends, first), minlength=len(ends))
    if (tokens[is_v] != 4).any() or (tokens[is_f] != 4).any():
        return None
    vl, fl = np.flatnonzero(is_v), np.flatnonzero(is_f)
    with warnings.catch_warnings():  # a token it cannot read ends the array early: the counts below catch it
        warnings.simplefilter("ignore")
        V = np.fromstring(_line_bytes(buf, starts, ends, vl), dtype=np.float64, sep=" ")  # correctly rounded
        Fv = np.fromstring(_line_bytes(buf, starts, ends, fl), dtype=np.int64, sep=" ")
    if len(V) != 3 * len(vl) or len(Fv) != 3 * len(fl) or Fv.min() < 1:
        return None
    return V.reshape(-1, 3), Fv.reshape(-1, 3) - 1, (fl + 1).tolist()


def duplicate_rows(a: np.ndarray) -> int:
    """How many rows of ``a`` (N, D) repeat an earlier one: ``len(a) - len(np.unique(a, axis=0))``, by a lexsort
    (np.unique's row sort takes a second for a scan's million vertices); non-finite values take np.unique."""
    a = np.asarray(a)
    if len(a) < 2 or (a.dtype.kind == "f" and not np.isfinite(a).all()):
        return int(len(a) - len(np.unique(a, axis=0))) if len(a) else 0
    s = a[np.lexsort(a.T[::-1])]
    return int((s[1:] == s[:-1]).all(axis=1).sum())
