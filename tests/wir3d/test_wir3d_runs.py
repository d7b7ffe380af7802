"""End to end: ``wir3d abstract`` in a terminal from another folder (the progress line redrawn in place), the
same run through ``luigi --module tasks Abstract`` from the repository root with its output piped (plain
lines only, the same curves), and the README's Python example as written."""

from __future__ import annotations

import fcntl
import json
import os
import pty
import re
import select
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO, shared_mesh

pytestmark = pytest.mark.slow
WIR3D = Path(sys.executable).parent / "wir3d"
PROGRESS = re.compile(r"wir3d: (.+?\)): (?:\s*\d+%\|[^|]*\| )?iteration (\d+)/(\d+), loss \S+, "
                      r"(\d\d:\d\d) elapsed, (\S+) left")


def run_in_terminal(argv: list[str], cwd: Path, env: dict, timeout: float = 400) -> tuple[int, str]:
    """Run ``argv`` with stdin, stdout and stderr on a pseudo-terminal of 120 columns; (status, what it drew)."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 30, 120, 0, 0))
    attrs = termios.tcgetattr(slave)
    attrs[1] &= ~termios.ONLCR  # keep "\n" as written: every "\r" seen is one the program wrote
    termios.tcsetattr(slave, termios.TCSANOW, attrs)
    proc = subprocess.Popen(argv, cwd=cwd, env=env, stdin=slave, stdout=slave, stderr=slave, close_fds=True)
    os.close(slave)
    out, deadline = b"", time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            if select.select([master], [], [], 1.0)[0]:
                try:
                    data = os.read(master, 65536)
                except OSError:  # EIO: the terminal's last writer has gone
                    break
                if not data:
                    break
                out += data
            elif proc.poll() is not None:
                break
        else:
            proc.kill()
    finally:
        os.close(master)
    return proc.wait(timeout=60), out.decode("utf-8", "replace")


@pytest.fixture(scope="module")
def spot(procedural_meshes) -> Path:
    return shared_mesh("spot")


@pytest.fixture(scope="module")
def terminal_run(tmp_path_factory, spot):
    tmp = tmp_path_factory.mktemp("wir3d-terminal")
    anywhere = tmp / "somewhere"  # not the repository: no luigi.cfg here
    anywhere.mkdir()
    env = dict(os.environ, WIR3D_CACHE=str(tmp / "cache"), TERM="xterm")
    env.pop("WIR3D_QUIET", None)
    t0 = time.monotonic()
    status, text = run_in_terminal([str(WIR3D), "abstract", str(spot), "--preset", "smoke", "--curves", "20",
                                    "--out", str(tmp / "out")], anywhere, env)
    return {"status": status, "text": text, "out": tmp / "out", "cache": tmp / "cache", "seconds": time.monotonic() - t0,
            "cwd": anywhere}


@pytest.fixture(scope="module")
def piped_run(tmp_path_factory, spot):
    tmp = tmp_path_factory.mktemp("luigi-piped")
    env = dict(os.environ, WIR3D_CACHE=str(tmp / "cache"))
    env.pop("WIR3D_QUIET", None)
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-m", "luigi", "--module", "tasks", "Abstract", "--mesh", str(spot), "--preset",
                        "smoke", "--curves", "20", "--out", str(tmp / "out")], cwd=REPO, env=env,
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=400)
    return {"status": r.returncode, "text": r.stdout.decode(), "out": tmp / "out", "seconds": time.monotonic() - t0}


def _curves(folder: Path) -> tuple[np.ndarray, dict]:
    doc = json.loads((folder / "curves.json").read_text())
    return np.asarray([c["points"] for c in doc["curves"]]), doc["normalization"]


def test_in_a_terminal_the_progress_line_is_redrawn_with_the_iteration_and_the_time_left(terminal_run):
    assert terminal_run["status"] == 0, terminal_run["text"][-3000:]
    text = terminal_run["text"]
    assert "Traceback" not in text and not list(terminal_run["cwd"].iterdir())   # nothing written where it ran
    draws = [PROGRESS.search(d) for d in text.split("\r")]
    draws = [m for m in draws if m]
    stage1 = [(int(m.group(2)), m.group(5)) for m in draws if m.group(1).startswith("stage I (")]
    assert len(stage1) >= 2 and [i for i, _ in stage1] == sorted({i for i, _ in stage1}), text  # redrawn, counting up
    assert any(m.group(1).startswith("stage II (") for m in draws)
    assert all(re.fullmatch(r"\d\d:\d\d|\?", left) for _, left in stage1)
    assert "\x1b[K" in text                                                       # the line is cleared, not appended
    lines = [l.lstrip("\r") for l in text.replace("\x1b[K", "").split("\n") if l.strip("\r")]
    assert lines[-1].startswith("wir3d: done: ") and "curves" in lines[-1]          # the summary line, unchanged
    assert any(l.startswith("wir3d: stage I (") and l.endswith(")") for l in lines)  # the stage lines too


def test_piped_output_has_plain_lines_only_and_the_same_curves_as_the_terminal_run(terminal_run, piped_run):
    assert piped_run["status"] == 0, piped_run["text"][-3000:]
    text = piped_run["text"]
    assert "\r" not in text and "\x1b" not in text
    lines = text.splitlines()
    assert lines[0].startswith("wir3d: clean mesh (") and lines[-1].startswith("wir3d: done: ")
    per_stage: dict[str, int] = {}
    for m in filter(None, map(PROGRESS.match, lines)):
        per_stage[m.group(1)] = per_stage.get(m.group(1), 0) + 1
    assert all(n <= 1 + piped_run["seconds"] / 10 for n in per_stage.values()), per_stage
    a, b = _curves(terminal_run["out"]), _curves(piped_run["out"])
    assert a[1] == b[1] and a[0].shape == b[0].shape and np.array_equal(a[0], b[0])
    assert a[0].shape[0] > 0


def test_the_readme_python_example_runs_as_written(terminal_run, tmp_path, spot):
    """The example's relative paths from a checkout beside ../shared/meshes (linked here to the mesh the terminal
    run used), its stages from that run's cache: the same curves."""
    text = (REPO / "README.md").read_text()
    code = re.search(r"```python\n(from wir3d import abstract\n.*?)```", text, re.S).group(1)
    assert len(code.strip().splitlines()) <= 6, code
    repo = tmp_path / "main"
    repo.mkdir()
    link = tmp_path / "shared" / "meshes" / "spot" / "spot.obj"
    link.parent.mkdir(parents=True)
    link.symlink_to(spot)
    env = dict(os.environ, WIR3D_CACHE=str(terminal_run["cache"]))
    r = subprocess.run([sys.executable, "-c", code], cwd=repo, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    out = re.search(r'out="([^"]+)"', code).group(1)
    pts, norm = _curves(repo / out)
    ref = _curves(terminal_run["out"])
    assert norm == ref[1] and np.array_equal(pts, ref[0])
    printed = r.stdout.splitlines()
    assert printed[-2] == f"({len(pts)}, 4, 3)" and printed[-1].endswith(out)
