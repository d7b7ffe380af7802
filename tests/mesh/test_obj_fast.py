"""The OBJ reader's fast path for plain triangle files (scans) gives exactly the general reader's arrays, and anything
else goes to the general reader."""

from __future__ import annotations

import numpy as np
import pytest

import pipeline.mesh.obj as obj

PLAIN = "# a comment\nv 0 0 0\nv 1.5 0 0\n\nv 0 1e-3 0\nv 0.1234567890123 0 1\nf 1 2 3\nf 1 3 4\n"


def _general(path):
    orig = obj._read_plain_obj
    obj._read_plain_obj = lambda data: None
    try:
        return obj._read_obj(path)
    finally:
        obj._read_plain_obj = orig


@pytest.mark.parametrize("text", [
    PLAIN,
    PLAIN.replace("\n", "\r\n"),                       # Windows line ends
    PLAIN.rstrip("\n"),                                 # no line end after the last face
    PLAIN.replace("v 1.5 0 0", "v  1.5\t0   0 "),       # runs of spaces, a tab, a trailing space
    PLAIN.replace("\n\n", "\n   \n\n"),              # blank lines with spaces in them
    "#\n" + PLAIN + "# the end\n\n",
])
def test_the_fast_path_reads_a_plain_file_as_the_general_reader(tmp_path, text):
    p = tmp_path / "plain.obj"
    p.write_bytes(text.encode())
    assert obj._read_plain_obj(p.read_bytes()) is not None
    a, b = obj._read_obj(p), _general(p)
    for k in a.__dataclass_fields__:
        x, y = getattr(a, k), getattr(b, k)
        assert (np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y), k


@pytest.mark.parametrize("text", [
    PLAIN + "f -1 -2 -3\n",          # relative indices
    PLAIN + "f 1 2 3 4\n",           # a quad
    PLAIN + "f 1/1 2/2 3/3\n",       # texture indices
    PLAIN.replace("v 0 0 0", "v 0 0 0 1 0 0"),  # a vertex colour
    PLAIN + "usemtl red\n",
    PLAIN.replace("v 1.5", "v nan"),
    PLAIN + "  v 1 2 3\n",
    PLAIN + "v 1 2\n",                # two coordinates
    PLAIN + "f 1 2\n",                # two corners
    PLAIN + "f 1 2 3 # a comment\n",
    PLAIN.replace("\n", "\r"),       # old Mac line ends
    PLAIN + "vn 0 0 1\n",
])
def test_anything_else_takes_the_general_reader(text):
    assert obj._read_plain_obj(text.encode()) is None
